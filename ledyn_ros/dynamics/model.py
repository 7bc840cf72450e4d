"""The robot model: immutable kinematics and inertial parameters, and payloads (report §4.1).

A joint i moves its link by  H_i(q_i) = pre_i · motion_i(q_i + offset_i) · post_i  (4x4), where the
motion is a rotation about, or a translation along, the unit ``axis`` of the joint. Standard and
modified Denavit-Hartenberg links are special cases (see ``transforms.dh_split``), so are URDF
joints (``post`` = identity). Link l's inertial parameters are given in link frame l.

A model never changes after construction; a payload gives a new model (``with_payload``).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .errors import ModelError, PayloadError

REVOLUTE, PRISMATIC = "revolute", "prismatic"
JOINT_TYPES = (REVOLUTE, PRISMATIC)
PAYLOAD_MODELS = ("rigid_body", "paper")   # how a payload joins the last link (``with_payload``)

# Relative tolerance of the physical checks on an inertia tensor (symmetry, PSD, triangle inequality).
INERTIA_RTOL = 1e-9
GYRATION_FLOOR = 1e-3     # m: the least radius of gyration the tolerance above is taken of


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.flags.writeable = False
    return a


def check_inertial(mass, com, inertia, fail, slack: float = 0.0):
    """Check one rigid body (mass, COM (3,), inertia about the COM (3,3)); ``fail(field, msg)`` raises.

    Returns the three as float arrays. Rejects non-finite numbers, negative mass, a tensor that is
    not symmetric, not positive semi-definite, or whose principal moments break the triangle
    inequality (I_a + I_b >= I_c), which no real body can have. ``slack`` (>= 0) relaxes the
    triangle inequality to I_a + I_b >= (1 - slack)·I_c, for real data slightly off
    (:func:`triangle_excess` tells how far off a tensor is).
    """
    try:
        m = float(mass)
    except (TypeError, ValueError):
        fail("mass", f"must be a number, got {mass!r}")
    if not np.isfinite(m):
        fail("mass", f"must be finite, got {m}")
    if m < 0:
        fail("mass", f"must be >= 0, got {m}")
    try:
        c = np.asarray(com, dtype=float)
    except (TypeError, ValueError):
        fail("com", f"must be 3 numbers, got {com!r}")
    if c.shape != (3,):
        fail("com", f"must have 3 entries, got shape {c.shape}")
    if not np.all(np.isfinite(c)):
        fail("com", f"must be finite, got {c.tolist()}")
    try:
        I = np.asarray(inertia, dtype=float)
    except (TypeError, ValueError):
        fail("inertia", f"must be a 3x3 matrix of numbers, got {inertia!r}")
    if I.shape != (3, 3):
        fail("inertia", f"must be 3x3, got shape {I.shape}")
    if not np.all(np.isfinite(I)):
        fail("inertia", "must be finite")
    # rounding slack relative to the tensor, and never less than that of a body of this mass with
    # a 1 mm radius of gyration (a point mass written as -5e-20, as real descriptions have)
    scale = max(float(np.abs(I).max()), m * GYRATION_FLOOR ** 2, 1e-300)
    if np.abs(I - I.T).max() > INERTIA_RTOL * scale:
        fail("inertia", f"must be symmetric, got {I.tolist()}")
    lam = np.linalg.eigvalsh(0.5 * (I + I.T))
    tol = INERTIA_RTOL * scale
    if lam[0] < -tol:
        fail("inertia", f"must be positive semi-definite, eigenvalues {lam.tolist()}")
    if lam[0] + lam[1] < (1.0 - slack) * lam[2] - tol:
        fail("inertia", f"principal moments {lam.tolist()} break the triangle inequality "
                        f"I_a + I_b >= I_c by {100 * triangle_excess(I):.3g} %"
                        + (f" (more than the inertia tolerance {slack})" if slack else ""))
    return m, c, I


def triangle_excess(inertia) -> float:
    """How far a symmetric inertia tensor breaks the triangle inequality, relative to its largest
    principal moment: (I_c − I_a − I_b)/I_c, 0 when it holds."""
    lam = np.linalg.eigvalsh(0.5 * (np.asarray(inertia, dtype=float) + np.asarray(inertia, dtype=float).T))
    if lam[2] <= 0:
        return 0.0
    return max(0.0, float((lam[2] - lam[0] - lam[1]) / lam[2]))


def pseudo_inertia(mass: float, com, inertia_com) -> np.ndarray:
    """The pseudo-inertia matrix ^lJ of the report (the matrix after eq. 5, Paul 1981).

    J = ∫ [x y z 1]ᵀ [x y z 1] dm about the link origin, in the link frame: its top-left block is
    the second moment ∫ r rᵀ dm = ½ tr(I_o)·1 − I_o (I_o the inertia about the origin), so with zero
    products of inertia its diagonal is ((−Ixx + Iyy + Izz)/2, (Ixx − Iyy + Izz)/2,
    (Ixx + Iyy − Izz)/2) as printed in the report; the last column is (m x̄, m ȳ, m z̄, m).
    """
    c = np.asarray(com, dtype=float)
    Ic = np.asarray(inertia_com, dtype=float)
    second_moment = 0.5 * np.trace(Ic) * np.eye(3) - Ic + mass * np.outer(c, c)
    J = np.empty((4, 4))
    J[:3, :3] = second_moment
    J[:3, 3] = J[3, :3] = mass * c
    J[3, 3] = mass
    return J


def inertial_from_pseudo(J) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, COM, inertia about the COM) back from a pseudo-inertia matrix."""
    J = np.asarray(J, dtype=float)
    m = float(J[3, 3])
    c = J[:3, 3] / m if m > 0 else np.zeros(3)
    S = J[:3, :3] - m * np.outer(c, c)          # second moment about the COM
    Ic = np.trace(S) * np.eye(3) - S
    return m, c, Ic


@dataclass(frozen=True, eq=False)
class Link:
    """Inertial parameters of one link, in its own frame: mass, COM, inertia about the COM."""
    name: str
    mass: float
    com: np.ndarray
    inertia: np.ndarray

    @cached_property
    def J(self) -> np.ndarray:
        """Pseudo-inertia ^lJ (report, after eq. 5)."""
        return _frozen(pseudo_inertia(self.mass, self.com, self.inertia))


@dataclass(frozen=True, eq=False)
class Joint:
    name: str
    type: str                 # "revolute" | "prismatic"
    pre: np.ndarray           # 4x4, parent link frame -> joint frame (before the motion)
    axis: np.ndarray          # unit 3-vector in the joint frame
    offset: float             # added to q before the motion (DH θ or d offset)
    post: np.ndarray          # 4x4, joint frame after the motion -> child link frame
    lower: float = -np.inf
    upper: float = np.inf
    velocity: float = np.inf
    effort: float = np.inf
    damping: float = 0.0      # viscous friction f_v (URDF <dynamics damping>), N·m·s/rad or N·s/m
    friction: float = 0.0     # Coulomb friction f_c (URDF <dynamics friction>), N·m or N
    torque_offset: float = 0.0   # constant joint torque τ_0 (URDF <dynamics ledyn:offset>), N·m or N
    armature: float = 0.0        # rotor inertia I_a reflected to the joint (<dynamics ledyn:armature>), kg·m² or kg

    @property
    def prismatic(self) -> bool:
        return self.type == PRISMATIC


@dataclass(frozen=True, eq=False)
class Payload:
    """What the hand carries, in frame ``frame`` (None: the last link's frame)."""
    mass: float
    com: np.ndarray
    inertia: np.ndarray       # about the payload's own COM
    payload_model: str        # "rigid_body" (parallel-axis) | "paper" (report eq. 18)
    frame: str | None = None


@dataclass(frozen=True, eq=False)
class RobotModel:
    """A serial arm: joints, links, gravity. Immutable; see the module docstring for the kinematics."""
    name: str
    joints: tuple
    links: tuple              # the links as the arm carries them now (payload included)
    gravity: np.ndarray       # (3,), in the base frame, m/s²
    source: str = "<memory>"
    convention: str = "general"
    payload: Payload | None = None
    bare_links: tuple | None = field(default=None, repr=False)   # the links without payload
    # frames a payload may be given in: name -> (index of the link it is fixed to, 4x4 pose in that
    # link's frame); None: the last link's frame alone, under its name. See with_payload
    frames: dict | None = field(default=None, repr=False)
    warnings: tuple = field(default=(), repr=False)              # what loading let through, worded
    # moving joints of the description held rigid in the model (folded into a body): name -> position
    locked: dict = field(default_factory=dict, repr=False)
    # a kinematic tree: the parent joint of each joint, -1 for the base (None: the serial chain
    # i - 1); joints are ordered parents first
    parents: tuple | None = None
    # per joint None, or (master, multiplier, offset) for a mimic joint: q = multiplier·q_master +
    # offset (master: the index of a joint that mimics none), likewise q̇, q̈ without the offset
    mimic: tuple | None = None
    payload_link: int | None = None    # the link carrying the payload (None: the last one)

    def __post_init__(self):
        if len(self.joints) != len(self.links):
            raise ModelError(f"{len(self.joints)} joints but {len(self.links)} links", source=self.source)
        if len(self.joints) == 0:
            raise ModelError("a model needs at least one joint", source=self.source)
        names = [j.name for j in self.joints]
        if len(set(names)) != len(names):
            raise ModelError(f"joint names must be unique, got {names}", source=self.source, field="name")
        if self.bare_links is None:
            object.__setattr__(self, "bare_links", self.links)
        nj = len(self.joints)
        if self.parents is not None:
            if len(self.parents) != nj or any(not -1 <= p < i for i, p in enumerate(self.parents)):
                raise ModelError(f"parents must give each joint an earlier joint or -1, got {self.parents}",
                                 source=self.source, field="parents")
            if tuple(self.parents) == tuple(range(-1, nj - 1)):
                object.__setattr__(self, "parents", None)           # a chain after all
        if self.mimic is not None:
            if len(self.mimic) != nj or any(m is not None and (not 0 <= m[0] < nj or self.mimic[m[0]] is not None)
                                            for m in self.mimic):
                raise ModelError("mimic must give each joint None or (master, multiplier, offset) with a "
                                 "master that mimics none", source=self.source, field="mimic")
            if all(m is None for m in self.mimic):
                object.__setattr__(self, "mimic", None)

    # ---- names and sizes -------------------------------------------------------------------
    @property
    def n(self) -> int:
        """The number of coordinates: joints that mimic no other (every joint of most models)."""
        return len(self.coordinates)

    @cached_property
    def coordinates(self) -> tuple:
        """Indices of the joints that are coordinates (mimic none), in model order."""
        if self.mimic is None:
            return tuple(range(len(self.joints)))
        return tuple(i for i, m in enumerate(self.mimic) if m is None)

    @property
    def joint_names(self) -> list[str]:
        """Names of the coordinates: the joints states and torques are given for."""
        return [self.joints[i].name for i in self.coordinates]

    @property
    def serial(self) -> bool:
        """A serial chain, each joint its own coordinate (what the Lagrange-Euler terms need)."""
        return self.parents is None and self.mimic is None

    @property
    def body_parents(self) -> tuple:
        """The parent joint of each joint (-1: the base), for a chain or a tree."""
        return tuple(range(-1, len(self.joints) - 1)) if self.parents is None else tuple(self.parents)

    @property
    def link_names(self) -> list[str]:
        return [l.name for l in self.links]

    @cached_property
    def prismatic(self) -> np.ndarray:
        """Boolean mask of prismatic joints, in model order."""
        return _frozen([self.joints[i].prismatic for i in self.coordinates]).astype(bool)

    @cached_property
    def J(self) -> np.ndarray:
        """All pseudo-inertias, (n, 4, 4)."""
        return _frozen(np.stack([l.J for l in self.links]))

    @property
    def payload_frames(self) -> tuple:
        """Names of the frames ``with_payload(frame=)`` accepts, the last link frame first."""
        return tuple(self.frames) if self.frames else (self.links[-1].name,)

    @property
    def payload_index(self) -> int:
        """The index of the link that carries the payload (the one ``with_payload`` changes)."""
        return len(self.links) - 1 if self.payload_link is None else self.payload_link

    def frame_pose(self, frame: str | None) -> tuple:
        """(index of the link, pose 4x4 in that link's frame) of payload frame ``frame`` (None:
        the last link's frame); raises PayloadError listing the accepted frames for any other."""
        last = len(self.links) - 1
        if frame is None or (not self.frames and frame == self.links[-1].name):
            return last, np.eye(4)
        if not self.frames or frame not in self.frames:
            raise PayloadError(f"'{frame}' is not a frame rigidly attached to the last moving link "
                               f"'{self.links[-1].name}'; accepted: {', '.join(self.payload_frames)}",
                               field="frame")
        k, T = self.frames[frame]
        return int(k), np.asarray(T, dtype=float)

    @cached_property
    def has_friction(self) -> bool:
        """Whether any coordinate has viscous or Coulomb friction, a torque offset or an armature."""
        return any(self.joints[i].damping or self.joints[i].friction or self.joints[i].torque_offset
                   or self.joints[i].armature for i in self.coordinates)

    @cached_property
    def has_armature(self) -> bool:
        """Whether any coordinate has a rotor inertia (its friction part then needs q̈)."""
        return any(self.joints[i].armature for i in self.coordinates)

    def friction_torque(self, qd, *, qdd=None) -> np.ndarray:
        """Joint friction of the coordinates at velocities ``qd`` ((n,) or (N, n)):
        f_v·q̇ + f_c·sign(q̇) + τ_0 + I_a·q̈ per joint (``Joint.damping``, ``Joint.friction``,
        ``Joint.torque_offset``, ``Joint.armature``; from a URDF's ``<dynamics damping friction
        ledyn:offset ledyn:armature>``). A torque the motors supply on top of eq. (2)'s F, which
        stays the report's three-part split: the rotor inertia's I_a·q̈ is the motor's own, no part
        of D(q)q̈. ``qdd`` (the same shape) is needed when the model has an armature (ValueError
        without) and ignored otherwise. Zero when the model has none of them. Non-finite velocities
        give NaN where they are, as the split does."""
        qd = np.asarray(qd, dtype=float)
        if qd.shape[-1:] != (self.n,):
            raise ValueError(f"qd must have {self.n} entries per state, got shape {qd.shape}")
        joints = [self.joints[i] for i in self.coordinates]
        fv = np.array([j.damping for j in joints])
        fc = np.array([j.friction for j in joints])
        out = fv * qd + fc * np.sign(qd)
        if any(j.torque_offset for j in joints):
            out = out + np.array([j.torque_offset for j in joints])
        if self.has_armature:
            if qdd is None:
                raise ValueError("the model has rotor inertias (armature): its friction torque needs qdd")
            qdd = np.asarray(qdd, dtype=float)
            if qdd.shape != qd.shape:
                raise ValueError(f"qdd must have the shape of qd {qd.shape}, got {qdd.shape}")
            out = out + np.array([j.armature for j in joints]) * qdd
        return out

    @property
    def total_mass(self) -> float:
        return float(sum(l.mass for l in self.links))

    def derived(self, key: str, make):
        """A value derived from this (immutable) model, computed once by ``make()`` and kept.

        For caches of algorithms (compiled kernels and the like); never for state.
        """
        cache = self.__dict__.setdefault("_derived", {})
        if key not in cache:
            cache[key] = make()
        return cache[key]

    # ---- payloads (report §4.1) -----------------------------------------------------------
    def with_payload(self, mass: float, com=(0.0, 0.0, 0.0), inertia=None,
                     payload_model: str = "rigid_body", frame: str | None = None):
        """A new model whose hand carries ``mass`` kg; any payload this model had is replaced.

        payload_model="rigid_body": a body with its COM ``com`` and inertia about that COM
            ``inertia`` (3x3, default zero: a point mass), given in ``frame`` (default: the last
            link's frame; else one of ``payload_frames``, e.g. a URDF tool frame fixed to the last
            moving link, or on a tree a frame fixed to any link: COM and inertia are moved into
            that link's frame, c' = R c + p, I' = R I Rᵀ), joined to it by the parallel-axis
            theorem. Pseudo-inertias add: J_n' = J_n + J_load.
        payload_model="paper": the report's eq. 18, J_n' = (m_n + m_load)/m_n · J_n — the load
            takes the last link's COM and radii of gyration; ``com`` and ``inertia`` must be left
            at defaults.
        """
        if payload_model not in PAYLOAD_MODELS:
            raise PayloadError(f"unknown payload_model '{payload_model}', expected one of {PAYLOAD_MODELS}",
                               field="payload_model")
        inertia = np.zeros((3, 3)) if inertia is None else inertia

        def fail(fld, msg):
            raise PayloadError(msg, field=fld)

        k, T = self.frame_pose(frame)
        m, c, I = check_inertial(mass, com, inertia, fail)
        last = self.bare_links[k]
        if m == 0.0 and payload_model == "rigid_body" and not np.any(I):
            return self.without_payload()
        if payload_model == "paper":
            if np.any(c != 0) or np.any(I != 0):
                fail("payload_model", "the report's eq. 18 scales the last link; it takes no COM or "
                                      "inertia (use payload_model='rigid_body' for those)")
            if m > 0 and last.mass <= 0:
                fail("payload_model", f"eq. 18 needs a last link with mass, '{last.name}' has {last.mass}")
            J = last.J * ((last.mass + m) / last.mass) if m > 0 else last.J
        else:
            R = T[:3, :3]
            J = last.J + pseudo_inertia(m, R @ c + T[:3, 3], R @ I @ R.T)
        mn, cn, In = inertial_from_pseudo(J)
        loaded = Link(last.name, mn, _frozen(cn), _frozen(0.5 * (In + In.T)))
        payload = Payload(m, _frozen(c), _frozen(I), payload_model, frame) if m > 0 else None
        links = self.bare_links[:k] + (loaded,) + self.bare_links[k + 1:]
        return dataclasses.replace(self, links=links, payload=payload, bare_links=self.bare_links,
                                   payload_link=None if k == len(links) - 1 else k)

    def without_payload(self) -> "RobotModel":
        return dataclasses.replace(self, links=self.bare_links, payload=None, payload_link=None)

    def carrying(self, payload_model: str, mass: float, com=(0.0, 0.0, 0.0), inertia=None,
                 frame: str | None = None) -> "RobotModel":
        """The model carrying a payload as a message describes one (mass, COM, inertia about the
        COM, in ``frame``: see ``with_payload``), joined as ``payload_model`` says: the one place
        that choice is made. "paper" (eq. 18) uses the mass alone — the load takes the last link's
        COM and radii of gyration, so a COM, inertia or frame given is not used; "rigid_body" uses
        them all. A mass of 0 is an empty hand: the model without payload."""
        if payload_model not in PAYLOAD_MODELS:
            raise PayloadError(f"unknown payload_model '{payload_model}', expected one of "
                               f"{PAYLOAD_MODELS}", field="payload_model")
        if mass == 0.0:
            return self if self.payload is None else self.without_payload()
        if payload_model == "paper":
            return self.with_payload(mass, payload_model="paper")
        return self.with_payload(mass, com=com, inertia=inertia, payload_model="rigid_body", frame=frame)
