"""The MuJoCo model of an arm, built from the project's URDF export, and payloads on its hand.

Nothing here calls the project's dynamics: MuJoCo reads the URDF (``to_urdf``) and computes the
motion with its own algorithms. Only the model's kinematic/inertial *parameters* are shared.

The URDF gets a ``<mujoco><compiler .../></mujoco>`` block so that MuJoCo keeps the parameters as
written: ``balanceinertia="false"`` (no silent inertia "repair"), ``inertiafromgeom="false"`` (the
``<inertial>`` elements are the truth; there are no geoms), ``fusestatic="false"`` (the massless
hand-frame body, fixed to the last link, stays a body of its own: it is the frame payloads are given
in), ``discardvisual="true"``.

MuJoCo refuses two things a model may contain (see ``doc/sim.md``):

- a moving body with zero mass ("mass and inertia of moving bodies must be larger than mjMINVAL"),
  e.g. the PUMA 560's link 1 (mass 0, Izz 0.35);
- an inertia tensor with a zero principal moment ("inertia must have positive eigenvalues"), e.g. the
  planar arm's thin rods (Ixx = 0 about the rod's own axis).

For those, and only those, the build raises the value to ``REGULARIZE`` (1e-12 kg or kg·m²) and
records a note saying what it changed. A mass of 1e-12 kg at the link's COM, or a principal moment
of 1e-12 kg·m², changes a joint torque by at most 1e-12 × (a length² × an acceleration, or an angular
acceleration / velocity²) — below 1e-9 relative for every arm in ``config/`` (the cross-check test
measures it). For the two cases in ``config/`` the change is exactly zero: the PUMA link-1 COM lies on
joint 1's axis with no joint before it, and the planar arm only ever turns about z.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field

import mujoco
import numpy as np

REGULARIZE = 1e-12
INTEGRATORS = {
    "euler": mujoco.mjtIntegrator.mjINT_EULER,            # semi-implicit Euler
    "rk4": mujoco.mjtIntegrator.mjINT_RK4,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
}

COMPILER_BLOCK = ('<mujoco><compiler angle="radian" balanceinertia="false" inertiafromgeom="false" '
                  'fusestatic="false" discardvisual="true" autolimits="true"/></mujoco>')


class SimModelError(ValueError):
    """A model or option the simulation cannot use; the message names it."""


def mujoco_urdf(robot) -> str:
    """The URDF export of ``robot`` with the MuJoCo compiler block inserted after ``<robot ...>``."""
    from ledyn_ros.dynamics.urdf_export import to_urdf

    text = to_urdf(robot)
    out, count = re.subn(r"(<robot\b[^>]*>)", lambda mt: mt.group(1) + "\n  " + COMPILER_BLOCK, text, count=1)
    if count != 1:
        raise SimModelError("the URDF export has no <robot> element")
    return out


def payload_from_values(mass, com=(0.0, 0.0, 0.0), inertia=None):
    """Validate a payload (mass kg, COM (3,) m, inertia about the COM (3, 3) kg·m², hand frame).

    Returns (mass, com, inertia) as floats/arrays; raises SimModelError naming the bad field.
    """
    try:
        m = float(mass)
        c = np.asarray(com, dtype=float).reshape(3)
        I = np.zeros((3, 3)) if inertia is None else np.asarray(inertia, dtype=float).reshape(3, 3)
    except (TypeError, ValueError):
        raise SimModelError("payload must be a mass, 3 COM numbers and a 3x3 inertia") from None
    if not np.isfinite(m) or m < 0:
        raise SimModelError(f"payload mass must be finite and >= 0, got {m}")
    if not np.all(np.isfinite(c)):
        raise SimModelError("payload com must be finite")
    if not np.all(np.isfinite(I)):
        raise SimModelError("payload inertia must be finite")
    scale = max(float(np.abs(I).max()), 1e-300)
    if np.abs(I - I.T).max() > 1e-9 * scale:
        raise SimModelError("payload inertia must be symmetric")
    lam = np.linalg.eigvalsh(0.5 * (I + I.T))
    if lam[0] < -1e-9 * scale or lam[0] + lam[1] < lam[2] - 1e-9 * scale:
        raise SimModelError(f"payload inertia is not a physical body (principal moments {lam.tolist()})")
    return m, c, 0.5 * (I + I.T)


def _quat_to_mat(q) -> np.ndarray:
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, np.asarray(q, dtype=float))
    return R.reshape(3, 3)


def _principal(I) -> tuple[np.ndarray, np.ndarray]:
    """Principal moments (3,) and the unit quaternion of the principal axes of a 3x3 tensor."""
    lam, V = np.linalg.eigh(0.5 * (I + I.T))
    if np.linalg.det(V) < 0:
        V[:, 2] = -V[:, 2]
    quat = np.empty(4)
    mujoco.mju_mat2Quat(quat, np.ascontiguousarray(V).reshape(9))
    return np.maximum(lam, 0.0), quat


def _parallel_axis(d) -> np.ndarray:
    d = np.asarray(d, dtype=float)
    return float(d @ d) * np.eye(3) - np.outer(d, d)


def combine_bodies(m1, c1, I1, m2, c2, I2):
    """One rigid body from two (mass, COM, inertia about the COM), all in one frame."""
    m = m1 + m2
    if m <= 0:
        return 0.0, np.zeros(3), np.zeros((3, 3))
    c = (m1 * np.asarray(c1) + m2 * np.asarray(c2)) / m
    I = I1 + m1 * _parallel_axis(c1 - c) + I2 + m2 * _parallel_axis(c2 - c)
    return m, c, 0.5 * (I + I.T)


@dataclass
class SimModel:
    """A compiled MuJoCo arm and how its joints and bodies map onto the ledyn model's."""
    robot: object                  # the ledyn RobotModel it was built from (no payload)
    mj: mujoco.MjModel
    joint_names: list
    qpos_adr: np.ndarray           # (n,) MuJoCo qpos address of model joint i
    dof_adr: np.ndarray            # (n,) MuJoCo dof address of model joint i
    last_body: int                 # body id of the last link
    hand_body: int                 # body id of the hand frame (payloads are given in it)
    notes: list = field(default_factory=list)
    payload: tuple | None = None   # (mass, com, inertia) now on the hand, hand frame
    _bare_last: tuple = None       # (mass, ipos, iquat, inertia) of the last body without payload

    @property
    def n(self) -> int:
        return len(self.joint_names)

    def hand_pose_in_last(self) -> tuple[np.ndarray, np.ndarray]:
        """(R, p) of the hand frame in the last link body's frame."""
        return _quat_to_mat(self.mj.body_quat[self.hand_body]), np.array(self.mj.body_pos[self.hand_body])

    def set_payload(self, mass, com=(0.0, 0.0, 0.0), inertia=None) -> None:
        """Put a payload on the hand, in place (replacing any earlier one); mass 0 removes it.

        The payload (COM and inertia about it in the hand frame) is taken into the last body's
        frame and merged with that body's own inertial by the parallel-axis theorem; the last body's
        body_mass/ipos/iquat/inertia are overwritten, and MuJoCo's derived constants recomputed.
        """
        if self.mj.nbody > 0 and "payload" in [self.mj.body(i).name for i in range(self.mj.nbody)]:
            raise SimModelError("this model was built with a payload body; rebuild it to change the payload")
        m2, c, I = payload_from_values(mass, com, inertia)
        m1, p1, q1, d1 = self._bare_last
        R1 = _quat_to_mat(q1)
        I1 = R1 @ np.diag(d1) @ R1.T
        Rh, ph = self.hand_pose_in_last()
        m, pc, Ic = combine_bodies(m1, p1, I1, m2, Rh @ c + ph, Rh @ I @ Rh.T)
        lam, quat = _principal(Ic)
        b = self.last_body
        self.mj.body_mass[b] = m
        self.mj.body_ipos[b] = pc
        self.mj.body_iquat[b] = quat
        self.mj.body_inertia[b] = lam
        mujoco.mj_setConst(self.mj, mujoco.MjData(self.mj))    # scratch data: the caller's state stays
        self.payload = (m2, c, I) if m2 > 0 else None

    # ---- state in model order ------------------------------------------------------------
    def get_state(self, data) -> tuple[np.ndarray, np.ndarray]:
        return np.array(data.qpos[self.qpos_adr]), np.array(data.qvel[self.dof_adr])

    def set_state(self, data, q, qd) -> None:
        data.qpos[self.qpos_adr] = q
        data.qvel[self.dof_adr] = qd
        mujoco.mj_forward(self.mj, data)

    def inverse(self, data, q, qd, qdd) -> np.ndarray:
        """MuJoCo's inverse dynamics (mj_inverse): the joint forces that give ``qdd`` at (q, qd)."""
        data.qpos[self.qpos_adr] = q
        data.qvel[self.dof_adr] = qd
        data.qacc[:] = 0.0
        data.qacc[self.dof_adr] = qdd
        mujoco.mj_inverse(self.mj, data)
        return np.array(data.qfrc_inverse[self.dof_adr])


def _regularize(spec, robot, notes) -> None:
    """Raise zero masses / principal moments of moving bodies to REGULARIZE (see module doc)."""
    link_names = {l.name for l in robot.bare_links}
    for body in spec.bodies:
        if body.name not in link_names:
            continue
        if body.mass < REGULARIZE:
            notes.append(f"{body.name}: mass {body.mass} -> {REGULARIZE} kg at its COM (MuJoCo needs a "
                         "moving body to have mass)")
            body.mass = REGULARIZE
        fi = np.array(body.fullinertia, dtype=float)
        if np.isnan(fi[0]):          # diagonal form
            I = np.diag(np.array(body.inertia, dtype=float))
            R = _quat_to_mat(body.iquat)
            I = R @ I @ R.T
        else:
            I = np.array([[fi[0], fi[3], fi[4]], [fi[3], fi[1], fi[5]], [fi[4], fi[5], fi[2]]])
        lam, V = np.linalg.eigh(I)
        low = lam < REGULARIZE
        if np.any(low):
            I2 = I + V[:, low] @ np.diag(REGULARIZE - lam[low]) @ V[:, low].T
            notes.append(f"{body.name}: principal moment(s) {lam[low].tolist()} -> {REGULARIZE} kg·m² "
                         "(MuJoCo needs positive principal moments)")
            body.fullinertia = [I2[0, 0], I2[1, 1], I2[2, 2], I2[0, 1], I2[0, 2], I2[1, 2]]
            body.explicitinertial = True


def build_sim_model(robot, *, timestep: float = 1e-3, integrator: str = "rk4", damping=None,
                    armature=None, frictionloss=None, joint_limits: bool = True,
                    payload=None) -> SimModel:
    """Compile the MuJoCo model of ``robot`` (a RobotModel, or a model name/path for ``load_model``).

    Gravity is the model's. Joint friction: ``damping`` (viscous, MuJoCo's joint damping) and
    ``frictionloss`` (Coulomb, MuJoCo's dry friction) default to the model's own
    (``Joint.damping``/``Joint.friction``, from a URDF's ``<dynamics>``: 0 for a model without
    them); scalars or per joint override. ``armature`` (rotor inertia, MuJoCo's joint armature)
    likewise defaults to the model's ``Joint.armature`` (``<dynamics ledyn:armature>``; 0
    without). A ``Joint.torque_offset`` is no MuJoCo joint attribute: ``sim.arm.SimArm`` subtracts
    it from the force it applies. So a *truth* model — its
    inertials and friction differing from the node's model, e.g. ``identify.simulate.perturbed`` —
    is simulated as given: MuJoCo's own dynamics, none of the project's.
    Joint limits act only where the model has finite limits (the URDF's placeholders never act).
    ``payload=(mass, com, inertia)`` (hand frame) builds it into the model as a separate body fixed
    to the hand (the "rebuild" way; ``SimModel.set_payload`` is the in-place way).
    """
    from ledyn_ros.dynamics import load_model

    if isinstance(robot, str):
        robot = load_model(robot)
    robot = robot.without_payload()
    if not (np.isfinite(timestep) and 0 < timestep <= 0.1):
        raise SimModelError(f"timestep must be in (0, 0.1] s, got {timestep}")
    if integrator not in INTEGRATORS:
        raise SimModelError(f"integrator must be one of {sorted(INTEGRATORS)}, got {integrator!r}")
    n = robot.n
    per_joint = {}
    if damping is None:
        damping = [float(j.damping) for j in robot.joints]
    if frictionloss is None:
        frictionloss = [float(j.friction) for j in robot.joints]
    if armature is None:
        armature = [float(j.armature) for j in robot.joints]
    for name, val in (("damping", damping), ("armature", armature), ("frictionloss", frictionloss)):
        a = np.broadcast_to(np.asarray(val, dtype=float), (n,)) if np.ndim(val) == 0 else np.asarray(val, float)
        if a.shape != (n,) or not np.all(np.isfinite(a)) or np.any(a < 0):
            raise SimModelError(f"{name} must be a number >= 0 or {n} of them, got {val!r}")
        per_joint[name] = a

    spec = mujoco.MjSpec.from_string(mujoco_urdf(robot))
    notes: list[str] = []
    _regularize(spec, robot, notes)
    spec.option.gravity = np.asarray(robot.gravity, dtype=float)
    spec.option.timestep = float(timestep)
    spec.option.integrator = INTEGRATORS[integrator]
    for i, joint in enumerate(robot.joints):
        mjj = spec.joint(joint.name)
        mjj.damping = [float(per_joint["damping"][i]), 0.0, 0.0]   # MuJoCo 4: [linear, higher orders]
        mjj.armature = float(per_joint["armature"][i])
        mjj.frictionloss = float(per_joint["frictionloss"][i])
        has_limits = np.isfinite(joint.lower) and np.isfinite(joint.upper)
        if joint_limits and has_limits:
            mjj.limited = mujoco.mjtLimited.mjLIMITED_TRUE
            mjj.range = [joint.lower, joint.upper]
        else:
            mjj.limited = mujoco.mjtLimited.mjLIMITED_FALSE
        mjj.actfrclimited = mujoco.mjtLimited.mjLIMITED_FALSE
    from ledyn_ros.dynamics.urdf_export import hand_frame_name

    hand_name = hand_frame_name(robot)
    if payload is not None:
        m2, c, I = payload_from_values(*payload)
        if m2 > 0:
            body = spec.body(hand_name).add_body()
            body.name = "payload"
            body.mass = m2
            body.ipos = c
            lam, quat = _principal(I)
            body.inertia = lam
            body.iquat = quat
            body.explicitinertial = True
    try:
        mj = spec.compile()
    except ValueError as exc:
        raise SimModelError(f"MuJoCo cannot compile '{robot.name}': {exc}") from None

    qpos_adr = np.array([mj.jnt_qposadr[mj.joint(j.name).id] for j in robot.joints])
    dof_adr = np.array([mj.jnt_dofadr[mj.joint(j.name).id] for j in robot.joints])
    last = mj.body(robot.bare_links[-1].name).id
    hand = mj.body(hand_name).id
    if mj.body_parentid[hand] != last:
        raise SimModelError(f"hand frame '{hand_name}' is not a child of '{robot.bare_links[-1].name}'")
    bare = (float(mj.body_mass[last]), np.array(mj.body_ipos[last]), np.array(mj.body_iquat[last]),
            np.array(mj.body_inertia[last]))
    sm = SimModel(robot, mj, robot.joint_names, qpos_adr, dof_adr, last, hand, notes, None, bare)
    if payload is not None and payload_from_values(*payload)[0] > 0:
        sm.payload = payload_from_values(*payload)
    return sm
