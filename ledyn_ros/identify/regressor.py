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
motion vectors (ω, v)), traced once per model on symbols (``trace_regressor``, the split's
``symbolic.py``: the arm's structural zeros and ones folded away, common subexpressions shared;
UR10: 1744 operations for its 360 entries) and evaluated on numpy columns over N states (numba's
batch with ``LEDYN_JIT=always``). ``matrix_numpy`` is the same recursion on arrays without the
trace, an independent second path kept for the tests. The forward pass gives each body's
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

from ..dynamics import jit, newton_euler as ne
from ..dynamics.model import RobotModel
from ..dynamics.symbolic import Graph, Kernel

PARAMS = ("m", "mx", "my", "mz", "ixx", "ixy", "iyy", "ixz", "iyz", "izz")   # Pinocchio's order
FRICTION_KINDS = ("viscous", "coulomb", "offset", "armature")
FRICTION_SHORT = {"viscous": "fv", "coulomb": "fc", "offset": "off", "armature": "ia"}
CHUNK = 4096          # states per pass: Y of a chunk stays a few MB

# the inertia tensor's basis matrices in PARAMS order (entries 4..9)
_IBASIS = np.zeros((6, 3, 3))
for _k, (_r, _c) in enumerate(((0, 0), (0, 1), (1, 1), (0, 2), (1, 2), (2, 2))):
    _IBASIS[_k, _r, _c] = _IBASIS[_k, _c, _r] = 1.0
_IBASIS_T = _IBASIS.transpose(2, 0, 1).reshape(3, 18)     # w @ this: the six Ī_k w side by side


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


def _mv(M, v):
    """Batched matrix times vector: (N, 3, 3) @ (N, 3) -> (N, 3)."""
    return (M @ v[..., None])[..., 0]


def _rot_rows(R, X):
    """R x for each row x of X: (N, 3, 3), (N, k, 3) -> (N, k, 3), as three broadcast products
    (numpy's batched matmul of 3×3 blocks costs more in overhead than in arithmetic)."""
    return (X[:, :, 0:1] * R[:, None, :, 0] + X[:, :, 1:2] * R[:, None, :, 1] + X[:, :, 2:3] * R[:, None, :, 2])


def _rodrigues(u, x):
    """Rotations (N, 3, 3) by angles x (N,) about the unit axis u."""
    c, s = np.cos(x), np.sin(x)
    K = np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    uu = np.outer(u, u)
    return (c[:, None, None] * np.eye(3) + s[:, None, None] * K + (1.0 - c)[:, None, None] * uu)


def _cross(a, b):
    """a × b on the last axis (broadcasting); np.cross's axis handling costs more than the product
    for the small batches of the excitation search."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


def _basis_inertia(k: int):
    """The spatial inertia (m, h, Ī) of the k-th unit parameter vector (PARAMS order), as floats."""
    e = np.eye(10)[k]
    I = inertia_from_params(e)
    return (float(e[0]), (float(e[1]), float(e[2]), float(e[3])), tuple(tuple(float(x) for x in r) for r in I))


def trace_regressor(model) -> Kernel:
    """The inertial regressor on symbols (q, q̇, q̈ of the n coordinates in): outputs Y[k, c] for
    coordinate k and inertial column c, row-major, n·10·bodies of them. The passes of
    ``newton_euler._trace_total`` with each body's wrench taken per unit parameter:
    F_ic = I(e_c) A_i + V_i ×* I(e_c) V_i, and τ_j = S_jᵀ X_{j←i}ᵀ F_ic up the ancestors."""
    g = Graph()
    n = model.n
    q = [g.input(f"q{i}") for i in range(n)]
    qd = [g.input(f"qd{i}") for i in range(n)]
    qdd = [g.input(f"qdd{i}") for i in range(n)]
    coord = {body: k for k, body in enumerate(model.coordinates)}
    drive = []
    for body in range(len(model.joints)):
        mim = None if model.mimic is None else model.mimic[body]
        drive.append((coord[body], 1.0, 0.0) if mim is None else (coord[mim[0]], float(mim[1]), float(mim[2])))
    parents = list(model.body_parents)
    base = (ne.ZERO6, ((0.0, 0.0, 0.0), ne._scale(-1.0, ne._const_vec(model.gravity))))
    V, A, frames, twists = [], [], [], []
    for i, parent in enumerate(parents):
        k, a, b = drive[i]
        qi = a * q[k] + b if b else (q[k] if a == 1.0 else a * q[k])
        qdi, qddi = (qd[k], qdd[k]) if a == 1.0 else (a * qd[k], a * qdd[k])
        Vp, Ap = (V[parent], A[parent]) if parent >= 0 else base
        E, p, S = ne._joint_step(model, i, parent, qi)
        frames.append((E, p))
        twists.append(S)
        Sqd = ne._scale6(qdi, S)
        V.append(ne._vadd6(ne._X(E, p, Vp), Sqd))
        A.append(ne._vadd6(ne._vadd6(ne._X(E, p, Ap), ne._scale6(qddi, S)), ne._crm(V[i], Sqd)))
    nb = len(parents)
    Y = [[0.0] * (10 * nb) for _ in range(n)]
    for i in range(nb):
        for c in range(10):
            I = _basis_inertia(c)
            F = ne._vadd6(ne._inertia_times(I, A[i]), ne._crf(V[i], ne._inertia_times(I, V[i])))
            j = i
            while j >= 0:
                s_, vs = twists[j]
                t = ne._dot(s_, F[0]) + ne._dot(vs, F[1])
                k, a, _ = drive[j]
                Y[k][10 * i + c] = Y[k][10 * i + c] + (t if a == 1.0 else a * t)
                if parents[j] < 0:
                    break
                E, p = frames[j]
                F = ne._XT(E, p, F)
                j = parents[j]
    return Kernel(g, [y for row in Y for y in row], name=ne._kernel_name("regressor", model))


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
        arguments, else the model's own ``damping``/``friction``/``torque_offset``/``armature``
        from ``<dynamics>``, else 0)."""
        pi = np.zeros(self.p)
        for b, (joint, link) in enumerate(zip(self.model.joints, self.model.links)):
            pi[10 * b:10 * b + 10] = self.to_joint_frame(b, params_of_body(link.mass, link.com, link.inertia))
        coords = [self.model.joints[i] for i in self.model.coordinates]
        given = {"viscous": viscous, "coulomb": coulomb}
        own = {"viscous": [getattr(j, "damping", 0.0) for j in coords],
               "coulomb": [getattr(j, "friction", 0.0) for j in coords],
               "offset": [getattr(j, "torque_offset", 0.0) for j in coords],
               "armature": [getattr(j, "armature", 0.0) for j in coords]}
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
        self._inertial(q, qd, qdd, Y)
        self._friction(q, qd, qdd, Y)
        return Y[0] if one else Y

    @cached_property
    def kernel(self) -> Kernel:
        """The traced inertial regressor (``trace_regressor``), once per model structure."""
        return self.model.derived("identify_regressor", lambda: trace_regressor(self.model))

    def _inertial(self, q, qd, qdd, Y) -> None:
        """The inertial columns of Y: by the kernel's compiled batch (numba, as the split's:
        ``jit.batch_wanted``) or its numpy form, CHUNK states at a time."""
        N, n = q.shape
        kern = self.kernel
        ni = self.n_inertial
        # numba's batch only when asked for (LEDYN_JIT=always): the regressor's kernel has ~1700
        # (UR) to ~5000 operations, a compile of minutes, where numpy's columns take ~30 µs a state
        fn = kern.batch_compiled(3, n) if jit.mode() == "always" and jit.batch_wanted(N) else None
        if fn is not None:
            out = np.empty((1, N, n * ni))
            args = (*(np.ascontiguousarray(x) for x in (q, qd, qdd)), np.zeros(0), out)
            jit.run_split(lambda lo, hi: fn(*args, lo, hi), N)
            Y[:, :, :ni] = out[0].reshape(N, n, ni)
            return
        for lo in range(0, N, CHUNK):
            hi = min(N, lo + CHUNK)
            cols = np.concatenate((q[lo:hi], qd[lo:hi], qdd[lo:hi]), axis=1).T.copy()
            res = kern.array(*cols)
            block = Y[lo:hi, :, :ni]
            for idx, v in enumerate(res):
                block[:, idx // ni, idx % ni] = v

    def _friction(self, q, qd, qdd, Y) -> None:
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

    def matrix_numpy(self, q, qd, qdd) -> np.ndarray:
        """Y by the array recursion below (no symbolic trace): an independent second path."""
        q, qd, qdd = (np.atleast_2d(np.asarray(x, dtype=float)) for x in (q, qd, qdd))
        Y = np.zeros((q.shape[0], self.model.n, self.p))
        for lo in range(0, q.shape[0], CHUNK):
            hi = min(q.shape[0], lo + CHUNK)
            self._fill(q[lo:hi], qd[lo:hi], qdd[lo:hi], Y[lo:hi])
        return Y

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
        Vs, As, R0s, p0s, S0s = [], [], [], [], []
        for i in range(nb):
            k, a, b = drive[i]
            x, xd, xdd = a * q[:, k] + b, a * qd[:, k], a * qdd[:, k]
            BR, Bp, u, prism, off = fixed[i]
            if prism:
                R = np.broadcast_to(BR, (N, 3, 3))
                p = Bp + (x + off)[:, None] * (BR @ u)
                S = np.concatenate((np.zeros(3), u))
            else:
                R = BR @ _rodrigues(u, x + off)
                p = np.broadcast_to(Bp, (N, 3))
                S = np.concatenate((u, np.zeros(3)))
            Rt = np.swapaxes(R, 1, 2)
            # E = Rᵀ: parent -> child coordinates; motion transform (w, v) -> (E w, E (v + w × r))
            par = parents[i]
            if par >= 0:
                wp, vp = Vs[par]
                awp, avp = As[par]
                R0 = R0s[par] @ R
                p0 = p0s[par] + _mv(R0s[par], p)
                w = _mv(Rt, wp)
                v = _mv(Rt, vp + _cross(wp, p))
                aw = _mv(Rt, awp)
                av = _mv(Rt, avp + _cross(awp, p))
            else:
                R0, p0 = R, p
                w = v = aw = np.zeros((N, 3))
                av = _mv(Rt, np.broadcast_to(-g, (N, 3)))
            sw, sv = S[:3], S[3:]
            w = w + xd[:, None] * sw
            v = v + xd[:, None] * sv
            # A_i = X A_p + S q̈ + V × S q̇  (motion cross: (w × sw, w × sv + v × sw))
            aw = aw + xdd[:, None] * sw + xd[:, None] * _cross(w, sw)
            av = av + xdd[:, None] * sv + xd[:, None] * (_cross(w, sv) + _cross(v, sw))
            Vs.append((w, v)), As.append((aw, av)), R0s.append(R0), p0s.append(p0)
            # the joint's twist in base coordinates, as a motion vector at the base origin
            sw0, sv0 = R0 @ sw, R0 @ sv
            S0s.append(np.concatenate((sw0, sv0 + _cross(p0, sw0)), axis=1))   # (N, 6)
        for i in range(nb):
            K = self._body_columns(Vs[i], As[i])              # (N, 10, 6): wrench per parameter, frame i
            # to base coordinates (moment about the base origin): f0 = R0 f, n0 = R0 n + p0 × f0
            R0 = R0s[i]
            f0 = _rot_rows(R0, K[:, :, 3:])
            n0 = _rot_rows(R0, K[:, :, :3]) + _cross(p0s[i][:, None, :], f0)
            K0 = np.concatenate((n0, f0), axis=2)
            j = i
            while j >= 0:                                     # τ_j = S_jᵀ F for every ancestor j (eq. 2 by RNE)
                k, a, _ = drive[j]
                col = np.einsum("nkc,nc->nk", K0, S0s[j])
                Y[:, k, 10 * i:10 * i + 10] += col if a == 1.0 else a * col
                j = parents[j]
        self._friction(q, qd, qdd, Y)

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
            out[:, 1:4, :3] = _cross(np.eye(3)[None], pv[:, None, :])        # h × v, h = e_c
            out[:, 1:4, 3:] = -_cross(np.eye(3)[None], pw[:, None, :])       # −h × w
            out[:, 4:, :3] = (pw @ _IBASIS_T).reshape(N, 6, 3)   # Ī_k w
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
