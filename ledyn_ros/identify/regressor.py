"""The joint-torque regressor: τ = Y(q, q̇, q̈)·π, linear in the inertial and friction parameters.

    from ledyn_ros.dynamics import load_model
    from ledyn_ros.identify.regressor import Regressor
    reg = Regressor(load_model("puma560"), friction=("viscous", "coulomb"))
    Y = reg.matrix(q, qd, qdd)          # (N, n, p): N states, n coordinates, p parameters
    tau = Y @ reg.nominal()             # equal to inverse_dynamics(model, q, qd, qdd) (+ friction)
    reg.names                           # "link_1.m", "link_1.mx", ..., "joint_1.fv", ...

**Parameters.** Per moving body b (every joint of the model, a mimic joint's body included, in
model order) the 10 standard inertial parameters, in Pinocchio's order and convention:

    π_b = [m, m·c_x, m·c_y, m·c_z, I_xx, I_xy, I_yy, I_xz, I_yz, I_zz]

with c the centre of mass and I the inertia tensor **about the origin of the body's joint frame**
(the frame after the joint's motion, in which the joint's twist is (u, 0) or (0, u)), in that
frame's axes: I = I_c + m·(cᵀc·1 − c cᵀ). For a URDF model this frame is the child link's own frame
(the one Pinocchio uses), for every body, the last included; for a DH model it is the frame after
the joint's motion, before the link's constant ``post`` (``transforms.dh_split``): ``to_link_frame``
converts. Then per coordinate k, as asked by ``friction``, a column of

    "viscous" q̇_k (f_v, N·m·s/rad), "coulomb" sign(q̇_k) (f_c, N·m), "offset" 1 (N·m),
    "armature" q̈_k (rotor inertia reflected to the joint, kg·m²)

so τ_k = (rigid-body part)_k + f_v,k q̇_k + f_c,k sign(q̇_k) + offset_k + I_a,k q̈_k.

**Algorithm.** The recursive Newton-Euler pass of ``dynamics/newton_euler.py`` (Featherstone 2008,
motion vectors (ω, v)), vectorised over the N states in numpy: the forward pass gives each body's
velocity V_i and acceleration A_i (gravity as the base acceleration A_0 = (0, −g)); the body's
wrench F_i = I_i A_i + V_i ×* I_i V_i is linear in π_i, F_i = K_i(V_i, A_i) π_i (6×10); the joint
force of each ancestor j of i (i included) is S_jᵀ X_{j←i}ᵀ K_i, the backward pass applied to the
ten columns of K_i. The result is the regressor of eq. (2) of the report (F = D(q)q̈ + C + G is
linear in the pseudo-inertias ^lJ, whose entries are linear maps of π: ``pseudo_inertia``).
A mimic joint's body takes its master's coordinate scaled (q = a·q_m + b), and its force adds a·τ
to the master's row (as ``newton_euler._on_coordinates``).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from ..dynamics.model import RobotModel

PARAMS = ("m", "mx", "my", "mz", "ixx", "ixy", "iyy", "ixz", "iyz", "izz")   # Pinocchio's order
FRICTION_KINDS = ("viscous", "coulomb", "offset", "armature")
FRICTION_SHORT = {"viscous": "fv", "coulomb": "fc", "offset": "off", "armature": "ia"}
CHUNK = 4096          # states per pass: Y of a chunk stays a few MB

# the inertia tensor's basis matrices in PARAMS order (entries 4..9)
_IBASIS = np.zeros((6, 3, 3))
for _k, (_r, _c) in enumerate(((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2))):
    _IBASIS[_k, _r, _c] = _IBASIS[_k, _c, _r] = 1.0


def inertia_from_params(p) -> np.ndarray:
    """The 3×3 inertia tensor of entries 4..9 of a parameter vector (PARAMS order)."""
    p = np.asarray(p, dtype=float)
    return np.einsum("k,kij->ij", p[4:10], _IBASIS)


def params_of_body(mass: float, com, inertia_com) -> np.ndarray:
    """π (PARAMS order) of a body: mass, COM (3,) and inertia about the COM (3×3), all in the frame
    whose origin the inertia is to be taken about."""
    c = np.asarray(com, dtype=float)
    I = np.asarray(inertia_com, dtype=float) + mass * (np.dot(c, c) * np.eye(3) - np.outer(c, c))
    return np.array([mass, *(mass * c), I[0, 0], I[0, 1], I[1, 1], I[0, 2], I[1, 2], I[2, 2]])


def body_of_params(p) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, COM, inertia about the COM) of π; a massless body gets COM 0 and its I as given."""
    p = np.asarray(p, dtype=float)
    m = float(p[0])
    I = inertia_from_params(p)
    if m <= 0.0:
        return m, np.zeros(3), I
    c = p[1:4] / m
    return m, c, I - m * (np.dot(c, c) * np.eye(3) - np.outer(c, c))


def pseudo_inertia_of(p) -> np.ndarray:
    """The 4×4 pseudo-inertia J of π (the report's ^lJ after eq. 5; Wensing et al. 2017, eq. 7):
    [[Σ, h], [hᵀ, m]] with Σ = ∫ r rᵀ dm = ½ tr(I)·1 − I about the same origin, h = m·c. Linear in π.
    """
    p = np.asarray(p, dtype=float)
    I = inertia_from_params(p)
    J = np.empty((4, 4))
    J[:3, :3] = 0.5 * np.trace(I) * np.eye(3) - I
    J[:3, 3] = J[3, :3] = p[1:4]
    J[3, 3] = p[0]
    return J


def transform_params(p, T) -> np.ndarray:
    """π of the same body in another frame: ``T`` (4×4) is the pose of the frame π is given in,
    expressed in the new frame (x_new = T x_old)."""
    m, c, Ic = body_of_params(p)
    R, t = np.asarray(T, dtype=float)[:3, :3], np.asarray(T, dtype=float)[:3, 3]
    if m <= 0.0:
        return params_of_body(0.0, np.zeros(3), R @ Ic @ R.T)
    return params_of_body(m, R @ c + t, R @ Ic @ R.T)


def _rodrigues(u, x):
    """Rotations (N, 3, 3) by angles x (N,) about the unit axis u."""
    c, s = np.cos(x), np.sin(x)
    K = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    uu = np.outer(u, u)
    return (c[:, None, None] * np.eye(3) + s[:, None, None] * K + (1.0 - c)[:, None, None] * uu)


def _cross(a, b):
    return np.cross(a, b)


@dataclass(frozen=True)
class Regressor:
    """The regressor of ``model`` (see the module docstring); ``friction``: the friction columns
    per coordinate, a subset of FRICTION_KINDS, in that order."""
    model: RobotModel
    friction: tuple = ("viscous", "coulomb")

    def __post_init__(self):
        fr = tuple(self.friction)
        bad = [f for f in fr if f not in FRICTION_KINDS]
        if bad:
            raise ValueError(f"unknown friction columns {bad}, expected some of {FRICTION_KINDS}")
        object.__setattr__(self, "friction", tuple(f for f in FRICTION_KINDS if f in fr))

    # ---- layout -------------------------------------------------------------------------------
    @property
    def bodies(self) -> int:
        return len(self.model.joints)

    @property
    def n_inertial(self) -> int:
        return 10 * self.bodies

    @property
    def p(self) -> int:
        return self.n_inertial + len(self.friction) * self.model.n

    @cached_property
    def names(self) -> tuple:
        out = [f"{link.name}.{nm}" for link in self.model.links for nm in PARAMS]
        for jn in self.model.joint_names:
            out += [f"{jn}.{FRICTION_SHORT[f]}" for f in self.friction]
        return tuple(out)

    def friction_column(self, joint: int, kind: str) -> int:
        """The column of coordinate ``joint``'s friction parameter ``kind``."""
        return self.n_inertial + joint * len(self.friction) + self.friction.index(kind)

    # ---- parameter vectors ----------------------------------------------------------------------
    def nominal(self, viscous=None, coulomb=None) -> np.ndarray:
        """π of the model's own links (payload included), and its friction (per coordinate: the
        arguments, else the model's own ``damping``/``friction`` from ``<dynamics>``, else 0)."""
        pi = np.zeros(self.p)
        for b, (joint, link) in enumerate(zip(self.model.joints, self.model.links)):
            pi[10 * b:10 * b + 10] = self.to_joint_frame(b, params_of_body(link.mass, link.com, link.inertia))
        coords = [self.model.joints[i] for i in self.model.coordinates]
        given = {"viscous": viscous, "coulomb": coulomb}
        own = {"viscous": [getattr(j, "damping", 0.0) for j in coords],
               "coulomb": [getattr(j, "friction", 0.0) for j in coords]}
        for kind in self.friction:
            vals = given.get(kind)
            vals = own.get(kind, [0.0] * self.model.n) if vals is None else np.broadcast_to(vals, (self.model.n,))
            for k in range(self.model.n):
                pi[self.friction_column(k, kind)] = float(vals[k])
        return pi

    def to_joint_frame(self, body: int, p_link) -> np.ndarray:
        """π of body ``body`` given in its model link frame, in its joint frame (via ``post``)."""
        return transform_params(p_link, self.model.joints[body].post)

    def to_link_frame(self, body: int, p_joint) -> np.ndarray:
        """π of body ``body`` given in its joint frame, in its model link frame."""
        post = np.asarray(self.model.joints[body].post, dtype=float)
        R, t = post[:3, :3], post[:3, 3]
        inv = np.eye(4)
        inv[:3, :3], inv[:3, 3] = R.T, -R.T @ t
        return transform_params(p_joint, inv)

    # ---- the regressor ----------------------------------------------------------------------------
    def matrix(self, q, qd, qdd, out=None) -> np.ndarray:
        """Y, (N, n, p), for states (N, n) (or one state (n,): then (n, p))."""
        q, qd, qdd = (np.asarray(x, dtype=float) for x in (q, qd, qdd))
        one = q.ndim == 1
        q, qd, qdd = (np.atleast_2d(x) for x in (q, qd, qdd))
        N, n = q.shape
        if n != self.model.n or qd.shape != q.shape or qdd.shape != q.shape:
            raise ValueError(f"states must be (N, {self.model.n}), got {q.shape}, {qd.shape}, {qdd.shape}")
        Y = np.zeros((N, n, self.p)) if out is None else out
        for lo in range(0, N, CHUNK):
            hi = min(N, lo + CHUNK)
            self._fill(q[lo:hi], qd[lo:hi], qdd[lo:hi], Y[lo:hi])
        return Y[0] if one else Y

    @cached_property
    def _structure(self):
        m = self.model
        coord = {body: k for k, body in enumerate(m.coordinates)}
        # per body: (coordinate index, multiplier, offset)
        drive = []
        for body in range(len(m.joints)):
            mim = None if m.mimic is None else m.mimic[body]
            if mim is None:
                drive.append((coord[body], 1.0, 0.0))
            else:
                drive.append((coord[mim[0]], float(mim[1]), float(mim[2])))
        fixed = []
        parents = m.body_parents
        for i, joint in enumerate(m.joints):
            before = np.asarray(m.joints[parents[i]].post, dtype=float) if parents[i] >= 0 else np.eye(4)
            B = before @ np.asarray(joint.pre, dtype=float)
            u = np.asarray(joint.axis, dtype=float)
            fixed.append((B[:3, :3].copy(), B[:3, 3].copy(), u / np.linalg.norm(u), joint.prismatic,
                          float(joint.offset)))
        return tuple(drive), tuple(parents), tuple(fixed)

    def _fill(self, q, qd, qdd, Y) -> None:
        drive, parents, fixed = self._structure
        N = q.shape[0]
        g = np.asarray(self.model.gravity, dtype=float)
        nb = len(drive)
        Rs, ps, Ss, Vs, As = [], [], [], [], []
        for i in range(nb):
            k, a, b = drive[i]
            x, xd, xdd = a * q[:, k] + b, a * qd[:, k], a * qdd[:, k]
            BR, Bp, u, prism, off = fixed[i]
            if prism:
                Rm = np.broadcast_to(np.eye(3), (N, 3, 3))
                R = np.broadcast_to(BR, (N, 3, 3))
                p = Bp + (x + off)[:, None] * (BR @ u)
                S = np.concatenate((np.zeros(3), u))
            else:
                Rm = _rodrigues(u, x + off)
                R = BR @ Rm
                p = np.broadcast_to(Bp, (N, 3))
                S = np.concatenate((u, np.zeros(3)))
            # E = Rᵀ: parent -> child coordinates; motion transform (w, v) -> (E w, E (v + w × r))
            par = parents[i]
            if par >= 0:
                wp, vp = Vs[par]
                awp, avp = As[par]
            else:
                wp = vp = awp = np.zeros((N, 3))
                avp = np.broadcast_to(-g, (N, 3))
            w = np.einsum("nji,nj->ni", R, wp)
            v = np.einsum("nji,nj->ni", R, vp + _cross(wp, p))
            aw = np.einsum("nji,nj->ni", R, awp)
            av = np.einsum("nji,nj->ni", R, avp + _cross(awp, p))
            sw, sv = S[:3], S[3:]
            w = w + xd[:, None] * sw
            v = v + xd[:, None] * sv
            # A_i = X A_p + S q̈ + V × S q̇  (motion cross: (w × sw, w × sv + v × sw))
            aw = aw + xdd[:, None] * sw + xd[:, None] * _cross(w, np.broadcast_to(sw, (N, 3)))
            av = av + xdd[:, None] * sv + xd[:, None] * (_cross(w, np.broadcast_to(sv, (N, 3)))
                                                         + _cross(v, np.broadcast_to(sw, (N, 3))))
            Rs.append(R), ps.append(p), Ss.append(S), Vs.append((w, v)), As.append((aw, av))
        for i in range(nb):
            K = self._body_columns(Vs[i], As[i])              # (N, 10, 6): wrench per parameter
            j = i
            while j >= 0:
                k, a, _ = drive[j]
                S = Ss[j]
                Y[:, k, 10 * i:10 * i + 10] += a * (K[:, :, :3] @ S[:3] + K[:, :, 3:] @ S[3:])
                par = parents[j]
                if par < 0:
                    break
                # force transform child -> parent: f' = R f, n' = R n + r × f'
                R, p = Rs[j], ps[j]
                f = np.einsum("nij,nkj->nki", R, K[:, :, 3:])
                nn = np.einsum("nij,nkj->nki", R, K[:, :, :3]) + _cross(p[:, None, :], f)
                K = np.concatenate((nn, f), axis=2)
                j = par
        col = self.n_inertial
        nf = len(self.friction)
        for kk, kind in enumerate(self.friction):
            for k in range(self.model.n):
                c = col + k * nf + kk
                if kind == "viscous":
                    Y[:, k, c] = qd[:, k]
                elif kind == "coulomb":
                    Y[:, k, c] = np.sign(qd[:, k])
                elif kind == "offset":
                    Y[:, k, c] = 1.0
                else:
                    Y[:, k, c] = qdd[:, k]

    @staticmethod
    def _body_columns(V, A) -> np.ndarray:
        """K (N, 10, 6) with F = I(π)·A + V ×* (I(π)·V) = Σ_k π_k K[:, k] (PARAMS order), where
        I(π)·(w, v) = (Ī w + h × v, m v − h × w)."""
        w, v = V
        aw, av = A
        N = w.shape[0]

        def inertia_times(pw, pv):
            out = np.zeros((N, 10, 6))
            out[:, 0, 3:] = pv                                   # m
            for c in range(3):                                   # h_c = m·c_c
                e = np.zeros(3)
                e[c] = 1.0
                out[:, 1 + c, :3] = _cross(np.broadcast_to(e, (N, 3)), pv)
                out[:, 1 + c, 3:] = -_cross(np.broadcast_to(e, (N, 3)), pw)
            out[:, 4:, :3] = np.einsum("kij,nj->nki", _IBASIS, pw)
            return out

        IA = inertia_times(aw, av)
        IV = inertia_times(w, v)
        # V ×* (n, f) = (w × n + v × f, w × f)
        wb, vb = w[:, None, :], v[:, None, :]
        cr = np.concatenate((_cross(wb, IV[:, :, :3]) + _cross(vb, IV[:, :, 3:]), _cross(wb, IV[:, :, 3:])), axis=2)
        return IA + cr

    def torques(self, pi, q, qd, qdd) -> np.ndarray:
        """Y(q, q̇, q̈)·π for states (N, n), in chunks (no full Y kept)."""
        q, qd, qdd = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, qd, qdd))
        out = np.empty(q.shape)
        for lo in range(0, q.shape[0], CHUNK):
            hi = min(q.shape[0], lo + CHUNK)
            out[lo:hi] = self.matrix(q[lo:hi], qd[lo:hi], qdd[lo:hi]) @ np.asarray(pi, dtype=float)
        return out
