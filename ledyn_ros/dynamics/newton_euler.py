"""Recursive Newton-Euler inverse dynamics, split into the report's three parts, compiled symbolically.

Independent of the Lagrange-Euler terms (``lagrange_euler.py``): it never forms D, P_ijk or a
pseudo-inertia, so agreement between the two is a real check (Silver 1982, ref. [11] of the report,
proves them equal). Spatial-vector form (Featherstone 2008), motion vectors (ω, v) with v the
velocity of the frame origin, everything in joint i's own frame (after its motion; the link frame
is that frame moved by the constant ``post``), where the joint's twist S_i is (u, 0) or (0, u):

    V_i = X_i V_{i-1} + S_i q̇_i                                  velocities
    A_i = X_i A_{i-1} + S_i q̈_i + V_i × S_i q̇_i                   accelerations (A_0 = (0, −g))
    F_i = I_i A_i + V_i ×* I_i V_i                               link wrenches
    τ_i = S_iᵀ (F_i + Σ_{children} X_jᵀ F_j)                     joint forces

The split follows from linearity: the inertial part D(q)q̈ is the pass with V = 0 and only q̈;
the gravity part P_i is the pass with V = 0 and only A_0 = (0, −g); the Coriolis/centripetal
part Σ_jk P_ijk q̇_j q̇_k is the pass with q̈ = 0 and no gravity.

A kinematic tree (``model.parents``) runs the same passes from each joint's parent, the backward
pass summing over the children as written; a mimic joint (q = multiplier·q_master + offset) takes
its master's coordinate and adds multiplier·τ to the master's force, so the outputs are the n
coordinates' (eq. 2 in those coordinates).

The algorithm is run once per arm on symbols (``symbolic.py``), which folds the arm's structural
zeros and ones away; the result is cached straight-line code evaluated on floats (one state,
``one_state.py``), in machine code over a batch, or on numpy arrays (``jit.py`` says which).
The payload link's ten inertial parameters (the last link's, unless the payload is given in a
frame fixed to another link of a tree) stay symbolic, so a payload change needs no recompiling.
"""
from __future__ import annotations

import hashlib
import re
import threading
from dataclasses import dataclass

import numpy as np

from . import jit, symbolic
from .symbolic import Graph, Kernel

# ---- 3-vector helpers on tuples of scalars (floats or symbols) ------------------------------


def _add(a, b):
    return (a[0] + b[0], a[1] + b[1], a[2] + b[2])


def _sub(a, b):
    return (a[0] - b[0], a[1] - b[1], a[2] - b[2])


def _scale(s, a):
    return (s * a[0], s * a[1], s * a[2])


def _cross(a, b):
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _dot(a, b):
    return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]


def _mv(M, v):
    return tuple(M[r][0] * v[0] + M[r][1] * v[1] + M[r][2] * v[2] for r in range(3))


def _mtv(M, v):
    return tuple(M[0][c] * v[0] + M[1][c] * v[1] + M[2][c] * v[2] for c in range(3))


def _mm(A, B):
    return tuple(tuple(A[r][0] * B[0][c] + A[r][1] * B[1][c] + A[r][2] * B[2][c] for c in range(3))
                 for r in range(3))


def _const_mat(M):
    return tuple(tuple(float(x) for x in row) for row in np.asarray(M)[:3, :3])


ROUNDING = 1e-15   # |x| below this in a fixed rotation is cos(±π/2)'s rounding (6.1e-17), not data


def _rotation_consts(M):
    """The fixed rotation M's entries as constants, those within ``ROUNDING`` of 0 or ±1 made exact:
    an rpy of ±π/2 (or a product of such) gives entries like cos(π/2) = 6.1e-17, which would keep
    every product with them in the kernel; taken as 0 the symbolic pass folds them away (Panda's
    split: 1634 operations instead of 2030). The change is below the rounding of the entries
    themselves, so the torques move by rounding only (tested against Pinocchio, which keeps them)."""
    R = np.array(np.asarray(M, dtype=float)[:3, :3])
    for exact in (0.0, 1.0, -1.0):
        R[np.abs(R - exact) < ROUNDING] = exact
    return _const_mat(R)


def _const_vec(v):
    return tuple(float(x) for x in np.asarray(v)[:3])


# ---- spatial algebra ---------------------------------------------------------------------------


def _X(E, r, V):
    """Motion vector from the parent frame to the child frame: E rotates parent→child coordinates,
    r is the child origin in parent coordinates."""
    w, v = V
    return (_mv(E, w), _mv(E, _add(v, _cross(w, r))))


def _XT(E, r, F):
    """Force vector from the child frame back to the parent frame (the transpose of _X)."""
    n, f = F
    fp = _mtv(E, f)
    return (_add(_mtv(E, n), _cross(r, fp)), fp)


def _crm(V, W):
    """Spatial motion cross product V × W."""
    return (_cross(V[0], W[0]), _add(_cross(V[0], W[1]), _cross(V[1], W[0])))


def _crf(V, F):
    """Spatial force cross product V ×* F."""
    return (_add(_cross(V[0], F[0]), _cross(V[1], F[1])), _cross(V[0], F[1]))


def _inertia_times(I, V):
    """Spatial inertia (m, h = m·c, Ī about the origin) times a motion vector."""
    m, h, Ibar = I
    w, v = V
    return (_add(_mv(Ibar, w), _cross(h, v)), _sub(_scale(m, v), _cross(h, w)))


def _vadd6(A, B):
    return (_add(A[0], B[0]), _add(A[1], B[1]))


def _scale6(s, A):
    return (_scale(s, A[0]), _scale(s, A[1]))


ZERO6 = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))


def payload_vector(model) -> tuple:
    """The payload link's parameters in kernel argument order: m, hx, hy, hz, Ixx, Iyy, Izz, Ixy, Ixz, Iyz
    (mass, first moment and inertia about the origin of the last joint's frame)."""
    k = model.payload_index
    m, h, I = _link_in_joint_frame(model.joints[k], model.links[k])
    return (m, h[0], h[1], h[2], I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2])


# ---- the kinematics of one joint on symbols --------------------------------------------------


def _joint_motion(joint, qi, before=None):
    """(R, p) of before · pre · motion(q), with the fixed parts as constants: the pose of joint i's
    frame in joint i-1's (``before`` = post_{i-1}, which the recursion carries over)."""
    u = np.asarray(joint.axis, dtype=float)
    x = qi + float(joint.offset) if joint.offset != 0.0 else qi
    if joint.prismatic:
        Rm = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
        pm = _scale(x, _const_vec(u))
    else:
        c, s = symbolic.cos(x), symbolic.sin(x)
        k = int(np.argmax(np.abs(u)))
        if abs(abs(u[k]) - 1.0) < 1e-15:        # an elementary rotation: exact zeros and ones
            sg = 1.0 if u[k] > 0 else -1.0
            s = sg * s
            if k == 0:
                Rm = ((1.0, 0.0, 0.0), (0.0, c, -s), (0.0, s, c))
            elif k == 1:
                Rm = ((c, 0.0, s), (0.0, 1.0, 0.0), (-s, 0.0, c))
            else:
                Rm = ((c, -s, 0.0), (s, c, 0.0), (0.0, 0.0, 1.0))
        else:                                    # Rodrigues: c·1 + s·[u]× + (1 − c)·u uᵀ
            K = ((0.0, -u[2], u[1]), (u[2], 0.0, -u[0]), (-u[1], u[0], 0.0))
            omc = 1.0 - c
            Rm = tuple(tuple((c if r == col else 0.0) + s * K[r][col] + omc * (u[r] * u[col])
                             for col in range(3)) for r in range(3))
        pm = (0.0, 0.0, 0.0)
    pre = np.asarray(joint.pre, dtype=float) if before is None else np.asarray(before) @ joint.pre
    pre_R, pre_p = _rotation_consts(pre), _const_vec(pre[:3, 3])
    return _mm(pre_R, Rm), _add(_mv(pre_R, pm), pre_p)


def joint_twist(joint):
    """S_i in joint i's own frame (after its motion): (u, 0) revolute, (0, u) prismatic."""
    u = _const_vec(joint.axis)
    return ((0.0, 0.0, 0.0), u) if joint.prismatic else (u, (0.0, 0.0, 0.0))


def _link_in_joint_frame(joint, link):
    """(m, h, Ī) of ``link`` about the origin of its joint's frame (the link frame is that frame
    moved by ``post``): constant, so the recursion can run in joint frames, where S_i is sparsest."""
    post = np.asarray(joint.post, dtype=float)
    R, p = post[:3, :3], post[:3, 3]
    m = float(link.mass)
    c = R @ np.asarray(link.com, dtype=float) + p
    Ic = R @ np.asarray(link.inertia, dtype=float) @ R.T
    return m, m * c, Ic + m * (np.dot(c, c) * np.eye(3) - np.outer(c, c))


def _symbols(model):
    """The kernel's inputs (q, qd, qdd of the n coordinates, the payload link's ten parameters, in
    this order) on a new graph, as q, qd, qdd of every joint (a mimic joint's are its master's,
    scaled and offset), and every link's spatial inertia in its joint's frame (constants, the
    last symbolic)."""
    g = Graph()
    n = model.n
    q = [g.input(f"q{i}") for i in range(n)]
    qd = [g.input(f"qd{i}") for i in range(n)]
    qdd = [g.input(f"qdd{i}") for i in range(n)]
    if model.mimic is not None:
        coord = {body: k for k, body in enumerate(model.coordinates)}
        qs, qds, qdds = [], [], []
        for body, mim in enumerate(model.mimic):
            if mim is None:
                k = coord[body]
                qs.append(q[k]), qds.append(qd[k]), qdds.append(qdd[k])
                continue
            k, mult, off = coord[mim[0]], float(mim[1]), float(mim[2])
            qs.append(mult * q[k] + off if off else mult * q[k])
            qds.append(mult * qd[k]), qdds.append(mult * qdd[k])
        q, qd, qdd = qs, qds, qdds
    pay = [g.input(nm) for nm in ("m", "hx", "hy", "hz", "ixx", "iyy", "izz", "ixy", "ixz", "iyz")]
    inertias = []
    for joint, link in zip(model.joints, model.links):
        m, h, Ib = _link_in_joint_frame(joint, link)
        inertias.append((m, _const_vec(h), _const_mat(Ib)))
    m, hx, hy, hz, ixx, iyy, izz, ixy, ixz, iyz = pay        # the payload link's: symbolic
    inertias[model.payload_index] = (m, (hx, hy, hz), ((ixx, ixy, ixz), (ixy, iyy, iyz), (ixz, iyz, izz)))
    return g, q, qd, qdd, inertias


def _kernel_name(kind: str, model) -> str:
    # the model's name only decorates the function; any text must make a valid identifier
    return f"{kind}_" + re.sub(r"\W", "_", model.name, flags=re.ASCII)


def _parents(model) -> list:
    """Each joint's parent joint, -1 for the base: the recursion's only view of the topology (a
    serial chain: joint i - 1; a tree: ``model.parents``, parents first). Both passes below follow
    it, the forward one from the parent, the backward one into the parent."""
    return list(model.body_parents)


def _on_coordinates(model, tau) -> list:
    """Joint forces of the n coordinates from those of every joint: a mimic joint's force acts on
    its master through q = multiplier·q_master + offset, so it adds multiplier·τ (the virtual work
    of the mimic joint written in the master's coordinate)."""
    if model.mimic is None:
        return tau
    out = {body: tau[body] for body in model.coordinates}
    for body, mim in enumerate(model.mimic):
        if mim is not None:
            out[mim[0]] = out[mim[0]] + float(mim[1]) * tau[body]
    return [out[body] for body in model.coordinates]


def _joint_step(model, i, parent, qi):
    """Joint i's frame in its parent's on symbols -- E (= Rᵀ: parent → child) and p -- and its
    twist S."""
    joint = model.joints[i]
    R, p = _joint_motion(joint, qi, before=model.joints[parent].post if parent >= 0 else None)
    E = tuple(tuple(R[c][r] for c in range(3)) for r in range(3))
    return E, p, joint_twist(joint)


def _joint_forces(F, frames, twists, parents) -> list:
    """The backward pass: τ_i = S_iᵀ (F_i + Σ_children X_jᵀ F_j) from the link wrenches F."""
    acc = list(F)
    tau = [None] * len(F)
    for i in reversed(range(len(F))):
        s, vs = twists[i]
        tau[i] = _dot(s, acc[i][0]) + _dot(vs, acc[i][1])
        if parents[i] >= 0:
            E, p = frames[i]
            acc[parents[i]] = _vadd6(acc[parents[i]], _XT(E, p, acc[i]))
    return tau


def _trace_total(model):
    """The plain RNEA (one forward pass with gravity, velocity and q̈ together, one backward
    pass) on symbols: the total F of eq. (2) only (PUMA 560: 672 operations, the split's 1061)."""
    g, q, qd, qdd, inertias = _symbols(model)
    parents = _parents(model)
    base = (ZERO6, ((0.0, 0.0, 0.0), _scale(-1.0, _const_vec(model.gravity))))    # V_0, A_0
    V, A, frames, twists, F = [], [], [], [], []
    for i, parent in enumerate(parents):
        Vp, Ap = (V[parent], A[parent]) if parent >= 0 else base
        E, p, S = _joint_step(model, i, parent, q[i])
        frames.append((E, p))
        twists.append(S)
        Sqd = _scale6(qd[i], S)
        V.append(_vadd6(_X(E, p, Vp), Sqd))
        A.append(_vadd6(_vadd6(_X(E, p, Ap), _scale6(qdd[i], S)), _crm(V[i], Sqd)))
        I = inertias[i]
        F.append(_vadd6(_inertia_times(I, A[i]), _crf(V[i], _inertia_times(I, V[i]))))
    return Kernel(g, _on_coordinates(model, _joint_forces(F, frames, twists, parents)),
                  name=_kernel_name("total", model))


def _trace_split(model):
    """The split RNEA on symbols (the three passes of the module docstring sharing V and the
    frames); outputs (inertial, coriolis, gravity, total), n each."""
    g, q, qd, qdd, inertias = _symbols(model)
    parents = _parents(model)
    base = (ZERO6, ZERO6, ZERO6, ((0.0, 0.0, 0.0), _scale(-1.0, _const_vec(model.gravity))))
    V, A_D, A_C, A_G = [], [], [], []
    frames, twists, F_D, F_C, F_G = [], [], [], [], []
    for i, parent in enumerate(parents):
        Vp, ADp, ACp, AGp = (V[parent], A_D[parent], A_C[parent], A_G[parent]) if parent >= 0 else base
        E, p, S = _joint_step(model, i, parent, q[i])
        frames.append((E, p))
        twists.append(S)
        Sqd = _scale6(qd[i], S)
        V.append(_vadd6(_X(E, p, Vp), Sqd))
        A_D.append(_vadd6(_X(E, p, ADp), _scale6(qdd[i], S)))
        A_C.append(_vadd6(_X(E, p, ACp), _crm(V[i], Sqd)))
        A_G.append(_X(E, p, AGp))
        I = inertias[i]
        F_D.append(_inertia_times(I, A_D[i]))
        F_C.append(_vadd6(_inertia_times(I, A_C[i]), _crf(V[i], _inertia_times(I, V[i]))))
        F_G.append(_inertia_times(I, A_G[i]))
    tau_D, tau_C, tau_G = (_on_coordinates(model, _joint_forces(F, frames, twists, parents))
                           for F in (F_D, F_C, F_G))
    total = [tau_D[i] + tau_C[i] + tau_G[i] for i in range(model.n)]
    return Kernel(g, tau_D + tau_C + tau_G + total, name=_kernel_name("split", model), groups=4)


# Kernels depend on the kinematics, gravity and links 1..n-1 only: payload variants share one.
_KERNELS: dict[tuple, Kernel] = {}
_LOCK = threading.Lock()


def _fingerprint(model) -> str:
    h = hashlib.sha256()
    h.update(np.asarray(model.gravity, dtype=float).tobytes())
    if not model.serial:                  # a chain's fingerprint stays what it was
        h.update(repr((model.parents, model.mimic)).encode())
    for j in model.joints:
        h.update(j.type.encode())
        for a in (j.pre, j.axis, j.post, [j.offset]):
            h.update(np.asarray(a, dtype=float).tobytes())
    if model.payload_link is not None:
        h.update(f"payload link {model.payload_link}".encode())
    for k, link in enumerate(model.links):
        if k == model.payload_index:
            continue
        for a in ([link.mass], link.com, link.inertia):
            h.update(np.asarray(a, dtype=float).tobytes())
    return h.hexdigest()


def _kernel(kind: str, trace, model) -> Kernel:
    key = (kind, _fingerprint(model))
    k = _KERNELS.get(key)
    if k is None:
        with _LOCK:
            k = _KERNELS.get(key)
            if k is None:
                k = _KERNELS[key] = trace(model)
    return k


@dataclass(frozen=True)
class Kernels:
    """A model's two kernels and the values of their payload inputs. Both take
    ``(*q, *qd, *qdd, *payload)``; ``split`` gives (inertial, coriolis, gravity, total), n each,
    ``total`` the total alone (the plain RNEA, ~60 % of the split's operations)."""
    split: Kernel
    total: Kernel
    payload: tuple


def kernels(model) -> Kernels:
    """The model's kernels, traced once per structure (shared by payload variants) and looked up
    once per model."""
    return model.derived("newton_euler", lambda: Kernels(_kernel("split", _trace_split, model),
                                                         _kernel("total", _trace_total, model),
                                                         payload_vector(model)))


CHUNK = 8192   # states per array pass: temporaries stay in cache (measured best of 1k-16k), memory bounded


def _batch(kern: Kernel, pay: tuple, q, qd, qdd, out) -> None:
    """The kernel's outputs for N states (q, qd, qdd of shape (N, n)) into ``out`` (groups, N, size):
    by the compiled batch (``jit.py``: numba, every core, bit for bit the one-state kernels) when
    ``jit.batch_wanted(N)``, else on numpy columns CHUNK states at a time."""
    N, n = q.shape
    fn = kern.batch_compiled(3, n) if jit.batch_wanted(N) else None
    if fn is not None:
        args = (*(np.ascontiguousarray(x) for x in (q, qd, qdd)), np.asarray(pay, dtype=float), out)
        jit.run_split(lambda lo, hi: fn(*args, lo, hi), N)
        return
    size = out.shape[2]
    for lo in range(0, N, CHUNK):
        hi = min(N, lo + CHUNK)
        cols = np.concatenate((q[lo:hi], qd[lo:hi], qdd[lo:hi]), axis=1).T.copy()
        res = kern.array(*cols, *pay)
        for k, v in enumerate(res if kern.groups == 1 else [v for part in res for v in part]):
            out[k // size, lo:hi, k % size] = v


def ne_split(model, q, qd, qdd) -> tuple:
    """(inertial, coriolis, gravity, total), each (N, n), for a batch q, qd, qdd of shape (N, n)
    (checked by the caller); one state at a time: :class:`~ledyn_ros.dynamics.one_state.OneState`."""
    k = kernels(model)
    res = np.empty((4, q.shape[0], model.n))
    _batch(k.split, k.payload, q, qd, qdd, res)
    return res[0], res[1], res[2], res[3]


def ne_total(model, q, qd, qdd) -> np.ndarray:
    """The total F of eq. (2) by the plain RNEA, (N, n), for a batch of shape (N, n)."""
    k = kernels(model)
    res = np.empty((1, q.shape[0], model.n))
    _batch(k.total, k.payload, q, qd, qdd, res)
    return res[0]
