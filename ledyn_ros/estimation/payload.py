"""The payload the hand carries, estimated online from the joint torques the arm reports.

A rigid body fixed to the payload link (the last moving link; on a tree the link a payload frame is
fixed to) adds to the joint forces of eq. (2) a term linear in its ten inertial parameters

    π = (m, m·cx, m·cy, m·cz, Ixx, Iyy, Izz, Ixy, Ixz, Iyz)          (inertia about the frame origin)

in a frame fixed to that link:  τ_payload = Y(q, q̇, q̈)·π  (``PayloadRegressor``). Y comes from the
core's own kinematics (``dynamics/newton_euler.py``, the forward pass of its module docstring, on
symbols): with V = (ω, v) and A = (α, a) the payload link's spatial velocity and acceleration in
its joint frame (gravity in A as A_0 = (0, −g)) and a_c = a + ω × v the classical acceleration of
the frame origin, the body's wrench  F = I·A + V ×* I·V  (the RNEA's link wrench) is

    n = Ī α + ω × (Ī ω) + h × a_c,        f = m a_c + α × h + ω × (ω × h)        (h = m·c),

linear in (m, h, Ī): one column of Φ(V, A) per parameter. The backward pass τ_i = S_iᵀ(F_i +
Σ X_jᵀ F_j) with that wrench alone (the transpose of the link's Jacobian) turns each column into
one column of Y. The trace is compiled like the core's kernels (``symbolic.py``, ``jit.py``): the
structural zeros of the arm fold away, so Y costs about as much as one RNEA pass.

A payload frame P other than the joint frame (a tool frame, ``payload_message_frames``) enters
through the pseudo-inertia (the report's ^lJ after eq. 5): J_B = T J_P Tᵀ for T the pose of P in
B, linear in π, so Y_P = Y_joint · M(T) with M a constant 10×10 matrix.

Estimation (:class:`PayloadEstimator`): the residual r = τ_measured − τ(q, q̇, q̈) − τ_friction(q, q̇, q̈)
of the model without payload (q̈ from a centred quadratic fit of q̇ on the stamps of a short window,
so a fixed delay of half the window) is fitted by recursive least squares with exponential
forgetting, kept in information form with a leak to a weak prior (so directions the motion does
not excite neither wind up nor drift), weighted by each joint's residual variance. The published
estimate is projected to a physically consistent body: m ≥ 0 and the 4×4 pseudo-inertia positive
semi-definite (Wensing, Kim & Slotine 2017, "Linear matrix inequalities for physically consistent
inertial parameter identification: a statistical perspective on the mass distribution", IEEE RA-L
3(1)), here by clipping its eigenvalues (the nearest such matrix in the Frobenius norm). A pick-up
or put-down is alarmed by a CUSUM of the normalised residual energy (Page 1954) and confirmed by a
challenger fit (``change.py``); states idle / converging / holding, with hysteresis on what is
published (``publication.py``). The fit is ``rls.py``'s, the body algebra ``body.py``'s.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ledyn_ros.dynamics import newton_euler as ne
from ledyn_ros.dynamics.newton_euler import (ZERO6, _add, _cross, _joint_forces, _joint_step, _mv,
                                             _on_coordinates, _parents, _scale, _symbols, _vadd6, _X,
                                             _crm, _scale6, _const_vec)
from ledyn_ros.dynamics.symbolic import Kernel

from .body import (PARAMETERS, Estimate, body_from_pi, consistent, frame_change, pi_from_body,  # noqa: F401
                   pi_of, pseudo_of)
from .change import ChangeDetector, blend_variance
from .publication import CONVERGING, HOLDING, IDLE, PublicationPolicy
from .reasons import KEYS, Refused
from .rls import HUBER_K, InformationFit

_INERTIA_UNITS = {"ixx": ((0, 0),), "iyy": ((1, 1),), "izz": ((2, 2),), "ixy": ((0, 1), (1, 0)),
                  "ixz": ((0, 2), (2, 0)), "iyz": ((1, 2), (2, 1))}


# ---- the regressor ---------------------------------------------------------------------------------
def _wrench_columns(V, A):
    """Φ(V, A): the wrench (n, f) of a unit of each parameter of π on a body with spatial velocity V
    and acceleration A (its joint frame), in PARAMETERS order (see the module docstring)."""
    w, v = V
    al, a = A
    ac = _add(a, _cross(w, v))                      # classical acceleration of the frame origin
    zero = (0.0, 0.0, 0.0)
    cols = [(zero, ac)]                             # m
    for e in ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0)):      # h = e
        cols.append((_cross(e, ac), _add(_cross(al, e), _cross(w, _cross(w, e)))))
    for name in PARAMETERS[4:]:                     # Ī with ones at these entries
        E = [[0.0] * 3 for _ in range(3)]
        for r, c in _INERTIA_UNITS[name]:
            E[r][c] = 1.0
        cols.append((_add(_mv(E, al), _cross(w, _mv(E, w))), zero))
    return cols


def _trace_regressor(model, k: int) -> Kernel:
    """Y of a body fixed to link ``k`` (π in joint k's frame) on symbols: outputs n×10, row major.
    Inputs are the core's: q, qd, qdd and the ten payload symbols, which Y does not use (pass 0)."""
    g, q, qd, qdd, _ = _symbols(model)
    parents = _parents(model)
    base = (ZERO6, ((0.0, 0.0, 0.0), _scale(-1.0, _const_vec(model.gravity))))   # V_0, A_0 = (0, −g)
    V, A, frames, twists = [], [], [], []
    for i, parent in enumerate(parents):
        Vp, Ap = (V[parent], A[parent]) if parent >= 0 else base
        E, p, S = _joint_step(model, i, parent, q[i])
        frames.append((E, p))
        twists.append(S)
        Sqd = _scale6(qd[i], S)
        V.append(_vadd6(_X(E, p, Vp), Sqd))
        A.append(_vadd6(_vadd6(_X(E, p, Ap), _scale6(qdd[i], S)), _crm(V[i], Sqd)))
    cols = []
    for F_k in _wrench_columns(V[k], A[k]):
        F = [ZERO6] * len(parents)
        F[k] = F_k
        cols.append(_on_coordinates(model, _joint_forces(F, frames, twists, parents)))
    out = [cols[c][i] for i in range(model.n) for c in range(len(PARAMETERS))]
    return Kernel(g, out, name=ne._kernel_name("payload_regressor", model))


class PayloadRegressor:
    """Y(q, q̇, q̈) (n×10) of a payload fixed to ``model``'s last moving link, π given in ``frame``
    (any of ``model.payload_frames``; None: the last link's own frame, as ``with_payload``).

        Y = PayloadRegressor(model, frame).at(q, qd, qdd)     # numpy (n, 10)
        Y @ pi == inverse_dynamics(model.carrying("rigid_body", m, c, I, frame), ...) − inverse_dynamics(model, ...)
    """

    def __init__(self, model, frame: str | None = None):
        self.model = model.without_payload()
        self.frame = frame
        self.n = model.n
        k, T_link = self.model.frame_pose(frame)
        self.link = k
        # the frame's pose in joint k's frame (the kernel's): the link frame is that frame moved by post
        self.pose = np.asarray(self.model.joints[k].post, dtype=float) @ T_link
        self.M = frame_change(self.pose)
        self.identity_frame = bool(np.allclose(self.pose, np.eye(4), rtol=0.0, atol=0.0))
        key = f"payload_regressor_{k}"
        self.kernel = self.model.derived(key, lambda: ne._kernel(key, lambda m: _trace_regressor(m, k), self.model))
        self._zeros = (0.0,) * len(PARAMETERS)

    def compile(self) -> str:
        """The kernel in machine code now (numba, ``dynamics/jit.py``); returns its status."""
        self.kernel.compiled()
        return self.kernel.jit_status

    def joint_frame(self, q, qd, qdd) -> np.ndarray:
        """Y for π in joint k's frame (the kernel's own), (n, 10)."""
        flat = self.kernel.one(*q, *qd, *qdd, *self._zeros)
        return np.array(flat, dtype=float).reshape(self.n, len(PARAMETERS))

    def at(self, q, qd, qdd) -> np.ndarray:
        """Y for π in ``frame``, (n, 10); q, q̇, q̈ sequences of n finite floats."""
        Y = self.joint_frame(q, qd, qdd)
        return Y if self.identity_frame else Y @ self.M

    def batch(self, q, qd, qdd) -> np.ndarray:
        """Y of N states (q, q̇, q̈ arrays (N, n), finite) for π in ``frame``: (N, n, 10)."""
        flat = batch_outputs(self.kernel, self._zeros, q, qd, qdd)[0]
        Y = flat.reshape(len(flat), self.n, len(PARAMETERS))
        return Y if self.identity_frame else Y @ self.M


def batch_outputs(kern: Kernel, consts, q, qd, qdd) -> np.ndarray:
    """A kernel's outputs for N states, (groups, N, size), in this thread: its compiled batch
    (``Kernel.batch_compiled``, bit for bit its one-state code) unless LEDYN_JIT=off or numba is
    missing, else its numpy form. Unlike the core's batch call this never waits for a large N: the
    estimator evaluates blocks of a few tens of states, where numpy's per-operation cost dominates."""
    from ledyn_ros.dynamics import jit
    q, qd, qdd = (np.ascontiguousarray(x, dtype=float) for x in (q, qd, qdd))
    N, n = q.shape
    size = len(kern._results) // kern.groups
    out = np.empty((kern.groups, N, size))
    fn = kern.batch_compiled(3, n) if jit.mode() != "off" else None
    if fn is not None:
        fn(q, qd, qdd, np.asarray(consts, dtype=float), out, 0, N)
        return out
    res = kern.array(*np.concatenate((q, qd, qdd), axis=1).T, *consts)
    for k, v in enumerate(res if kern.groups == 1 else [v for part in res for v in part]):
        out[k // size, :, k % size] = v
    return out




# ---- the estimator -----------------------------------------------------------------------------
STATES = (IDLE, CONVERGING, HOLDING)


@dataclass(frozen=True)
class EstimatorConfig:
    """The estimator's settings (the node's parameters of the same names, ``ros/params.py``)."""
    window: int = 21                 # samples of the centred q̈ fit (odd, >= 3): a delay of window // 2
    block: int = 100                 # samples evaluated together (vectorised): a further delay of up to this
    max_gap: float = 0.1             # s: a longer gap between stamps restarts the window
    clock_reset_step: float = 1.0    # s: a stamp this much before the last restarts the timeline (0: never)
    forgetting_time: float = 10.0    # s: time constant of the exponential forgetting
    min_mass: float = 0.1            # kg: a converged estimate lighter than this is no payload
    sigma_mass: float = 0.005        # kg: converged once σ(m) <= max(this, sigma_mass_rel · m) ...
    sigma_mass_rel: float = 0.004
    sigma_com: float = 0.002         # m: ... and σ(COM) <= max(this, sigma_moment / m) (with a payload)
    sigma_moment: float = 0.001      # kg·m: a light payload's COM matters as m·c
    settle_time: float = 0.5         # s: converged this long before an estimate is published
    republish_mass: float = 0.02     # relative: a held payload is published again when its mass moves
    republish_com: float = 0.005     # m: ... more than this fraction, or its COM more than this
    noise_floor: float = 0.01        # N·m: the least residual σ of a joint
    noise_time: float = 3.0          # s: time constant of the residual variance estimate
    noise_warmup: float = 1.0        # s of fitting after a (re)start before the residual measures the noise
    cusum_drift: float = 3.0         # the CUSUM's allowance: a change must raise the mean normalised
    cusum_threshold: float = 150.0   # residual energy by more than this; alarm at this sum
    cusum_clip: float = 25.0         # a sample adds at most this (an outlier alone never alarms)
    prior_mass: float = 20.0         # kg, σ of the weak prior (mass) ...
    prior_moment: float = 2.0        # kg·m (h = m·c) ...
    prior_inertia: float = 1.0       # kg·m² (about the frame origin); its leak holds unexcited directions
    inertia_radius: float = 0.03     # m: the published inertia's prior, a point mass at the COM with σ m·this²
    confirm_window: float = 0.3      # s: an alarm is a change once the challenger fits this much better ...
    confirm_ratio: float = 0.25      # ... (at most this share of the incumbent's residual energy) ...
    change_mass: float = 0.05        # kg: ... and holds another payload: the mass apart by more than this
    change_moment: float = 0.01      # kg·m: ... or m·c by more than this (and 3 σ either)
    confirm_time: float = 1.5        # s: an alarm not confirmed within this is dismissed

    def checked(self) -> "EstimatorConfig":
        """Itself, or ValueError naming the first bad setting."""
        if int(self.window) != self.window or self.window < 3 or self.window % 2 == 0:
            raise ValueError(f"window must be odd and >= 3, got {self.window}")
        if int(self.block) != self.block or self.block < 1:
            raise ValueError(f"block must be >= 1, got {self.block}")
        for name in ("forgetting_time", "sigma_mass", "sigma_com", "sigma_moment", "noise_floor", "noise_time",
                     "cusum_threshold", "cusum_clip", "prior_mass", "prior_moment", "prior_inertia", "max_gap",
                     "confirm_window", "confirm_time", "change_mass", "change_moment"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be > 0, got {v}")
        for name in ("min_mass", "sigma_mass_rel", "settle_time", "republish_mass", "republish_com",
                     "cusum_drift", "clock_reset_step", "noise_warmup", "inertia_radius"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"{name} must be >= 0, got {v}")
        if not (math.isfinite(self.confirm_ratio) and 0 < self.confirm_ratio <= 1):
            raise ValueError(f"confirm_ratio must be > 0 and <= 1, got {self.confirm_ratio}")
        if self.confirm_time < self.confirm_window:
            raise ValueError(f"confirm_time ({self.confirm_time}) must be >= confirm_window ({self.confirm_window})")
        return self


class _Matcher:
    """Where the model's joints sit in a message's name list (any order, extras ignored), cached
    for the last name list seen (a stream's list is fixed)."""

    def __init__(self, joint_names):
        self.joint_names = tuple(joint_names)
        self._key, self._idx = None, None

    def index(self, names) -> tuple:
        if names is self._key:
            return self._idx
        key = tuple(names)
        if key == self._key:
            return self._idx
        if not key:
            raise Refused("missing_joint", "message has no joint names")
        pos = {}
        for i, nm in enumerate(key):
            if nm in pos:
                raise Refused("duplicate_joint", f"joint '{nm}' appears twice")
            pos[nm] = i
        missing = [nm for nm in self.joint_names if nm not in pos]
        if missing:
            unknown = [nm for nm in key if nm not in self.joint_names]
            if unknown:
                raise Refused("unknown_joint", f"unknown joint(s) {unknown}, missing {missing}")
            raise Refused("missing_joint", f"missing joint(s) {missing}")
        self._key, self._idx = key, tuple(pos[nm] for nm in self.joint_names)
        return self._idx


def _pick(values, idx, n_names: int, field: str, empty: str) -> list:
    """The entries ``idx`` of one array field as floats, checked for length and finiteness; raises
    Refused naming the field. Plain floats: for a few joints several times cheaper than numpy."""
    if values is None or len(values) == 0:
        raise Refused(empty, f"{field} is empty")
    if len(values) != n_names:
        raise Refused("length_mismatch", f"{field} has {len(values)} entries for {n_names} names")
    every = values.tolist() if hasattr(values, "tolist") else values
    try:
        out = [float(every[i]) for i in idx]
    except (TypeError, ValueError):
        raise Refused("non_finite", f"{field} holds something that is no number") from None
    if not all(map(math.isfinite, out)):
        raise Refused("non_finite", f"{field} contains NaN or inf")
    return out


def centred_acceleration(t_ns, qd, window: int) -> np.ndarray:
    """q̈ at samples h .. N−h−1 (h = window // 2) from the quadratic least-squares fit of q̇ to
    the ``window`` samples centred on each, on their actual stamps (the Savitzky–Golay fit of
    ``analysis/acceleration.py``, mirrored here: the ROS layer never imports the analysis)."""
    t = np.asarray(t_ns, dtype=np.int64)
    h = window // 2
    N = len(t)
    if N < window:
        return np.empty((0, qd.shape[1]))
    step = np.diff(t)
    if step.min() == step.max():                 # evenly stamped: one set of weights for every centre
        dt = float(step[0]) * 1e-9
        w = _slope_weights(window) / (h * dt)
        return np.lib.stride_tricks.sliding_window_view(np.asarray(qd, dtype=float), window, axis=0) @ w
    centres = np.arange(h, N - h)
    idx = centres[:, None] + np.arange(-h, h + 1)[None, :]
    tau = (t[idx] - t[centres][:, None]) * 1e-9
    scale = np.abs(tau).max(axis=1)
    s = tau / scale[:, None]
    V = np.stack((np.ones_like(s), s, s * s), axis=2)                  # (M, W, 3)
    Vt = V.transpose(0, 2, 1)
    coef = np.linalg.solve(Vt @ V, Vt @ qd[idx])                      # (M, 3, n)
    return coef[:, 1] / scale[:, None]


_WEIGHTS: dict = {}


def _slope_weights(window: int) -> np.ndarray:
    """The weights giving the slope at the centre (per unit of s = offset / half-window) of the
    quadratic least-squares fit to ``window`` evenly spaced samples: row 1 of (VᵀV)⁻¹Vᵀ."""
    w = _WEIGHTS.get(window)
    if w is None:
        h = window // 2
        s = np.arange(-h, h + 1) / h
        V = np.stack((np.ones_like(s), s, s * s), axis=1)
        w = _WEIGHTS[window] = np.linalg.solve(V.T @ V, V.T)[1]
    return w


class PayloadEstimator:
    """The payload of ``model`` (a RobotModel; any payload it has is ignored) estimated from joint
    states with effort, fed one at a time, π in ``frame`` (one of
    ``urdf_export.payload_message_frames(model)``; None: the first). ``friction``: a callable
    (q, q̇, q̈) -> joint forces of the model's friction, on arrays (N, n) -> (N, n) (subtracted from
    the measured effort), or None. ``joint_names``: the names in messages, model order (default: the
    model's).

        est = PayloadEstimator(load_model("puma560"))
        out = est.feed(stamp_ns, names, position, velocity, effort)   # an Estimate to publish, or None
        est.state, est.estimate(), est.counts, est.residual_rms

    Samples are evaluated in blocks of ``config.block`` (vectorised, compiled kernels): ``feed``
    returns what the block it completes gives; ``flush()`` evaluates a partial block.
    """

    def __init__(self, model, frame: str | None = None, friction=None, config: EstimatorConfig | None = None,
                 joint_names=None):
        from ledyn_ros.dynamics.newton_euler import kernels
        from ledyn_ros.dynamics.urdf_export import payload_message_frames
        self.config = cfg = (config or EstimatorConfig()).checked()
        self.model = model.without_payload()
        self.n = n = self.model.n
        frames = payload_message_frames(self.model)
        self.frame = frames[0] if frame is None or frame == "" else frame
        if self.frame not in frames:
            raise ValueError(f"frame '{self.frame}' is not fixed to the last moving link; accepted: "
                             f"{', '.join(frames)}")
        self.regressor = PayloadRegressor(self.model, self.frame if self.model.frames else None)
        k = kernels(self.model)
        self._total, self._pay = k.total, k.payload
        self.friction = friction
        names = list(joint_names) if joint_names else list(self.model.joint_names)
        if len(names) != n:
            raise ValueError(f"{len(names)} joint names for the {n} joints of '{self.model.name}'")
        self.joint_names = tuple(names)
        self._matcher = _Matcher(names)
        self.counts = {key: 0 for key in KEYS}
        self.last_refusal = None
        self.received = self.used = self.changes = 0
        self.clock_resets = self.window_restarts = 0
        p = np.array([cfg.prior_mass] + [cfg.prior_moment] * 3 + [cfg.prior_inertia] * 6)
        self._prior = np.diag(1.0 / (p * p))
        self._var = np.ones(n)                   # residual variance per joint (N·m)², until measured
        self._var_seen = 0.0                     # s of residual the variance has seen
        self.fit = self._new_fit()
        self.detector = ChangeDetector(cfg, self._new_fit)
        self.policy = PublicationPolicy(cfg)
        self.last_detection_ns = None
        self.detections: list = []               # stamps of the changes detected (confirmed)
        self.reset()

    def _new_fit(self) -> InformationFit:
        return InformationFit(self._prior, self.config.forgetting_time)

    # ---- plumbing -----------------------------------------------------------------------------
    def compile(self) -> str:
        """The batch kernels (the model's total and the regressor) in machine code now (numba, disk
        cache: seconds the first time); returns the status."""
        from ledyn_ros.dynamics import jit
        if jit.mode() == "off":
            return "off (LEDYN_JIT=off)"
        self._total.batch_compiled(3, self.n)
        self.regressor.kernel.batch_compiled(3, self.n)
        return self.status

    @property
    def status(self) -> str:
        return self.regressor.kernel.batch_jit_status

    def reset(self):
        """Forget the fit and the timeline (a new run): state converging; what was published stays."""
        self._last_t = None
        self._clear_window()
        self.fit.reset()
        self.detector.reset()
        self.state = CONVERGING
        self.policy.converged_since = None

    def _clear_window(self):
        self._t, self._q, self._qd, self._tau = [], [], [], []
        self._fresh = 0                           # samples appended since the last evaluation

    # ---- one joint state ----------------------------------------------------------------------
    def feed(self, stamp_ns: int, names, position, velocity, effort):
        """Take one joint state (integer stamp; names; position, velocity, effort sequences in the
        names' order); returns the :class:`Estimate` to publish now (converged, beyond the
        hysteresis of the last one; mass 0 for an empty hand), else None. Bad input is counted in
        ``counts`` by reason and changes nothing (``last_refusal`` says what was wrong)."""
        self.received += 1
        try:
            idx = self._matcher.index(names)
            nn = len(names)
            q = _pick(position, idx, nn, "position", "empty_position")
            qd = _pick(velocity, idx, nn, "velocity", "empty_velocity")
            tau = _pick(effort, idx, nn, "effort", "empty_effort")
            t = int(stamp_ns)
            last = self._last_t
            out = None
            if last is not None and t <= last:
                step = self.config.clock_reset_step
                if t == last:
                    raise Refused("stamp_repeated", f"stamp {t} ns repeats the last one")
                if not (step > 0 and last - t >= step * 1e9):
                    raise Refused("stamp_backwards", f"stamp {t} ns is before the last {last} ns")
                self.clock_resets += 1          # a new timeline: the window starts again
                out = self._restart_window()
            elif last is not None and (t - last) > self.config.max_gap * 1e9:
                self.window_restarts += 1
                out = self._restart_window()
        except Refused as r:
            self.counts[r.reason] += 1
            self.last_refusal = r
            return None
        self._last_t = t
        self._t.append(t)
        self._q.append(q)
        self._qd.append(qd)
        self._tau.append(tau)
        self._fresh += 1
        if self._fresh >= self.config.block:
            return self._evaluate() or out
        return out

    def flush(self):
        """Evaluate the samples waiting for a full block (their centred windows permitting)."""
        return self._evaluate() if self._fresh else None

    def _restart_window(self):
        out = self.flush()
        self._clear_window()
        return out

    def _evaluate(self):
        """The samples whose centred window is complete: q̈, the model's torques, Y, then the fit."""
        W, h = self.config.window, self.config.window // 2
        self._fresh = 0
        if len(self._t) < W:
            return None
        t = np.array(self._t, dtype=np.int64)
        qd_all = np.array(self._qd)
        qdd = centred_acceleration(t, qd_all, W)
        keep = 2 * h                                  # the next evaluation's left context and centres to be
        c = slice(h, len(t) - h)
        tc, q, qd, tau = t[c], np.array(self._q[c]), qd_all[c], np.array(self._tau[c])
        self._t, self._q, self._qd, self._tau = (x[-keep:] for x in (self._t, self._q, self._qd, self._tau))
        ok = np.isfinite(qdd).all(axis=1)
        if not ok.all():
            self.counts["non_finite_acceleration"] += int((~ok).sum())
            self.last_refusal = Refused("non_finite_acceleration", "q̇ over the window gives no finite q̈")
            tc, q, qd, qdd, tau = tc[ok], q[ok], qd[ok], qdd[ok], tau[ok]
            if len(tc) == 0:
                return None
        tau_model = batch_outputs(self._total, self._pay, q, qd, qdd)[0]
        r = tau - tau_model
        if self.friction is not None:
            r = r - np.asarray(self.friction(q, qd, qdd), dtype=float).reshape(r.shape)
        Y = self.regressor.batch(q, qd, qdd)
        good = np.isfinite(r).all(axis=1) & np.isfinite(Y).all(axis=(1, 2))
        if not good.all():                            # torques that overflow: never into the fit
            self.counts["non_finite"] += int((~good).sum())
            self.last_refusal = Refused("non_finite", "the model's torques overflow to inf/NaN")
            tc, r, Y = tc[good], r[good], Y[good]
            if len(tc) == 0:
                return None
        self.used += len(tc)
        return self.update(tc, Y, r)


    # ---- the fit, the change detection, the state ------------------------------------------------
    def update(self, t_ns, Y, r):
        """States at stamps ``t_ns`` (N,) with their regressors Y (N, n, 10) and residuals r (N, n)
        of the model without payload: change detection, the fit, the state. Returns what
        :meth:`feed` does."""
        cfg = self.config
        fit = self.fit
        e, pred = fit.innovations(Y, r, self._var)
        # the CUSUM runs while converging too, from the fit's second warm-up on, so that a change
        # during convergence is not missed
        armed = self.state != CONVERGING or fit.time >= 2.0 * cfg.noise_warmup
        changed, challenger, quiet = self.detector.step(t_ns, Y, r, e, pred, self._var, armed, fit)
        self.last_residual = e[-1]
        if self.detector.unexplained is not None:         # a dismissed alarm: the residual is noise
            mean_sq, span = self.detector.unexplained
            self.detector.unexplained = None
            self._var = blend_variance(self._var, mean_sq, span, cfg.noise_time, cfg.noise_floor)
        self._measure_noise(t_ns, e, pred, quiet)
        if changed is not None:
            self._change(changed, challenger)
            return None
        if not fit.update(t_ns, Y, r, self._var, e, pred):
            return None
        self.state, out = self.policy.decide(fit, self.state, int(t_ns[-1]), self.detector.suspected,
                                             self.estimate)
        return out

    def _measure_noise(self, t_ns, e, pred, quiet):
        """The residual variance (the weights, the detection's scale), from the states where no
        change is in question, after the fit's warm-up."""
        cfg = self.config
        span = self.fit.span(int(t_ns[-1]))
        if not (self.fit.time >= cfg.noise_warmup and quiet.any() and span > 0):
            return
        a = 1.0 - math.exp(-span / cfg.noise_time) if self._var_seen >= cfg.noise_time \
            else span / (self._var_seen + span)
        e2 = np.minimum(e[quiet] ** 2, HUBER_K ** 2 * pred[quiet])          # an outlier counts as 3 σ
        self._var = np.maximum((1.0 - a) * self._var + a * e2.mean(axis=0), cfg.noise_floor ** 2)
        self._var_seen += span

    def _change(self, t_ns: int, challenger: InformationFit):
        """A pick-up or put-down, confirmed: the challenger's fit goes on (the published payload stays
        until it has converged)."""
        self.changes += 1
        self.last_detection_ns = t_ns
        self.detections.append(t_ns)
        self.fit = challenger
        self.state = CONVERGING
        self.policy.converged_since = None

    @property
    def changes_dismissed(self) -> int:
        """Alarms the confirmation dismissed (the residual rose, no other payload explained it)."""
        return self.detector.dismissed

    def sigmas(self) -> tuple[float, float]:
        """(σ of the mass, largest σ of the COM's coordinates; inf without mass) of the fit."""
        return self.fit.sigmas()

    @property
    def theta(self) -> np.ndarray:
        """The fit's π as it stands (not projected, the inertia not shrunk), in ``frame``."""
        return self.fit.theta.copy()

    def estimate(self) -> Estimate:
        """The current fit as a physically consistent body, its inertia shrunk toward a point mass
        where the data do not determine it (:meth:`InformationFit.body`)."""
        m, c, I = body_from_pi(self.fit.body(self.config.inertia_radius))
        sm, sc = self.fit.sigmas()
        return Estimate(m, c, 0.5 * (I + I.T), self.frame, sm, sc, int(self.fit.t or 0))

    def converged(self) -> bool:
        """See :meth:`InformationFit.converged`."""
        return self.fit.converged(self.config)

    @property
    def published_estimate(self) -> Estimate | None:
        return self.policy.published_estimate

    @property
    def published(self) -> int:
        return self.policy.published

    @property
    def residual_rms(self) -> float:
        """RMS over the joints of the residual's σ (N·m) as the detection weighs it."""
        return float(math.sqrt(float(np.mean(self._var))))
