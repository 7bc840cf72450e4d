"""The simulated arm's controller and state, without ROS: reference, feed-forward, PD, stepping.

Applied joint force at every physics step (time t, the sim's clock):

    τ = τ_ff + Kp (q_ref(t) − q) + Kd (q̇_ref(t) − q̇),   clipped to ±max_effort

τ_ff is the last feed-forward received, used only while it is younger than ``ff_timeout`` (else 0).
The reference (q, q̇, q̈ at its stamp t_r) is extrapolated to t with its own velocity and
acceleration, q_ref(t) = q + q̇ Δ + ½ q̈ Δ², Δ = t − t_r, for |Δ| up to ``extrapolate_max`` (a
reference stamped slightly ahead of the sim's clock, when the sim runs late, is taken back to the
sim's time the same way); after that it holds its position with zero velocity. τ goes into MuJoCo's qfrc_applied (joint space),
so nothing but MuJoCo's own dynamics acts between it and the motion.

Gains: given (per joint or one for all), or derived from a bandwidth (Hz) and damping ratio with
MuJoCo's mass-matrix diagonal at the start posture (``default_gains``), re-derived when a payload
changes the arm's inertia.
"""
from __future__ import annotations

from collections import Counter

import mujoco
import numpy as np

from .mjmodel import SimModel


class CommandRejected(ValueError):
    """A command (reference, feed-forward, payload) the arm refuses; ``reason`` is a short key."""

    def __init__(self, reason: str, message: str):
        self.reason = reason
        super().__init__(message)


def _gains(name, value, n):
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,) or not np.all(np.isfinite(a)) or np.any(a < 0):
        raise ValueError(f"{name} must be a number >= 0 or {n} of them, got {value!r}")
    return a


class SimArm:
    """A MuJoCo arm following a reference with PD plus feed-forward (see the module doc)."""

    def __init__(self, sim: SimModel, *, kp=None, kd=None, bandwidth: float = 4.0,
                 damping_ratio: float = 1.0, ff_timeout: float = 0.1, max_effort=np.inf,
                 extrapolate_max: float = 0.1, q0=None, qd0=None):
        self.sim = sim
        n = sim.n
        self.n = n
        self.data = mujoco.MjData(sim.mj)
        q0 = np.zeros(n) if q0 is None else _finite("q0", q0, n)
        qd0 = np.zeros(n) if qd0 is None else _finite("qd0", qd0, n)
        sim.set_state(self.data, q0, qd0)
        if kp is None or kd is None:
            if not (np.isfinite(bandwidth) and bandwidth > 0 and np.isfinite(damping_ratio)
                    and damping_ratio >= 0):
                raise ValueError(f"bandwidth must be > 0 Hz and damping_ratio >= 0, got {bandwidth}, "
                                 f"{damping_ratio}")
            kp0, kd0 = default_gains(sim, self.data, bandwidth, damping_ratio)
        self._derived = (kp is None or kd is None, float(bandwidth), float(damping_ratio), q0.copy(),
                         kp is None, kd is None)
        self.kp = kp0 if kp is None else _gains("kp", kp, n)
        self.kd = kd0 if kd is None else _gains("kd", kd, n)
        self.max_effort = _gains("max_effort", max_effort, n) if np.ndim(max_effort) else \
            np.full(n, float(max_effort))
        if not (np.isfinite(ff_timeout) and ff_timeout >= 0):
            raise ValueError(f"ff_timeout must be >= 0, got {ff_timeout}")
        self.ff_timeout = float(ff_timeout)
        self.extrapolate_max = float(extrapolate_max)
        # reference: hold the start posture until one arrives
        self.ref = (q0.copy(), np.zeros(n), np.zeros(n), 0.0)
        self.ff = np.zeros(n)
        self.ff_time = -np.inf
        self.applied = np.zeros(n)
        self.rejected = Counter()
        self.index = {name: i for i, name in enumerate(sim.joint_names)}
        # the per-step path (step, control, state) reads MuJoCo's arrays through views kept here and
        # plain slices where the model's joints are MuJoCo's qpos / dofs in order (every arm of
        # config/): at 1 kHz each numpy call and fancy index is a few µs of the sim's budget
        d = self.data
        self._qpos, self._qvel, self._qfrc = d.qpos, d.qvel, d.qfrc_applied
        self._qsel = _as_slice(sim.qpos_adr)
        self._dsel = _as_slice(sim.dof_adr)
        self._all_dofs = isinstance(self._dsel, slice) and sim.mj.nv == n
        self._timestep = float(sim.mj.opt.timestep)
        self._badqacc = d.warning[mujoco.mjtWarning.mjWARN_BADQACC]
        # a constant joint torque of the model (<dynamics ledyn:offset>): the motors supply it on
        # top of the motion's torque, so the joint gets τ − τ_0 (MuJoCo has no such attribute)
        off = np.array([float(sim.robot.joints[i].torque_offset) for i in sim.robot.coordinates])
        self._offset = off if off.any() else None

    # ---- inputs ---------------------------------------------------------------------------
    @property
    def time(self) -> float:
        return float(self.data.time)

    def set_feedforward(self, values, t: float | None = None) -> None:
        """Feed-forward joint forces in model order, received at sim time ``t`` (default now)."""
        try:
            a = np.asarray(values, dtype=float).ravel()
        except (TypeError, ValueError):
            raise self._reject("feedforward_type", "feed-forward must be numbers")
        if a.shape != (self.n,):
            raise self._reject("feedforward_length", f"feed-forward needs {self.n} values, got {a.size}")
        if not np.all(np.isfinite(a)):
            raise self._reject("feedforward_nonfinite", "feed-forward contains NaN or inf")
        self.ff = a
        self.ff_time = self.time if t is None else float(t)

    def set_reference(self, names, positions, velocities=(), accelerations=(), t: float | None = None):
        """A desired state; ``names`` in any order (extra names ignored; empty = model order).

        Empty velocities/accelerations mean zero.
        """
        names = list(names)
        try:
            pos = np.asarray(positions, dtype=float).ravel()
            vel = np.asarray(velocities, dtype=float).ravel()
            acc = np.asarray(accelerations, dtype=float).ravel()
        except (TypeError, ValueError):
            raise self._reject("reference_type", "reference must be numbers")
        m = len(names) if names else self.n
        if not names and pos.size != self.n:
            raise self._reject("reference_length", f"reference without names needs {self.n} positions")
        if pos.size != m or vel.size not in (0, m) or acc.size not in (0, m):
            raise self._reject("reference_length",
                               f"reference has {m} names, {pos.size} positions, {vel.size} velocities, "
                               f"{acc.size} accelerations")
        if names:
            if len(set(names)) != len(names):
                raise self._reject("reference_names", "reference has duplicate joint names")
            missing = [j for j in self.sim.joint_names if j not in names]
            if missing:
                raise self._reject("reference_names", f"reference lacks joints {missing}")
            order = np.array([names.index(j) for j in self.sim.joint_names])
        else:
            order = np.arange(self.n)
        q = pos[order]
        qd = vel[order] if vel.size else np.zeros(self.n)
        qdd = acc[order] if acc.size else np.zeros(self.n)
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(qd)) and np.all(np.isfinite(qdd))):
            raise self._reject("reference_nonfinite", "reference contains NaN or inf")
        self.ref = (q, qd, qdd, self.time if t is None else float(t))

    def set_payload(self, mass, com=(0.0, 0.0, 0.0), inertia=None, rederive_gains: bool = True) -> None:
        """Carry ``mass`` (kg) at ``com`` with ``inertia`` about it (hand frame; 0 kg: nothing), in
        place. ``rederive_gains=False`` keeps the gains as they are (sim_arm keeps the bare arm's, so
        that runs with and without a payload compare at the same gains)."""
        from .mjmodel import SimModelError
        try:
            self.sim.set_payload(mass, com, inertia)
        except SimModelError as exc:
            raise self._reject("payload", str(exc)) from None
        derived, bw, zeta, q0, kp_derived, kd_derived = self._derived
        if derived and rederive_gains:    # derived gains follow the arm's inertia (at the start posture)
            scratch = mujoco.MjData(self.sim.mj)
            self.sim.set_state(scratch, q0, np.zeros(self.n))
            kp, kd = default_gains(self.sim, scratch, bw, zeta)
            if kp_derived:
                self.kp = kp
            if kd_derived:
                self.kd = kd

    def _reject(self, reason, msg):
        self.rejected[reason] += 1
        return CommandRejected(reason, msg)

    # ---- the control law and stepping --------------------------------------------------------
    def reference_at(self, t: float):
        q, qd, qdd, tr = self.ref
        dt = t - tr
        if dt < -self.extrapolate_max:        # from the future (clocks apart): take it as it is
            dt = 0.0
        if dt > self.extrapolate_max:
            dt = self.extrapolate_max
            return q + qd * dt + 0.5 * qdd * dt * dt, np.zeros(self.n)
        return q + qd * dt + 0.5 * qdd * dt * dt, qd + qdd * dt

    def feedforward_at(self, t: float) -> np.ndarray:
        return self.ff if t - self.ff_time <= self.ff_timeout else np.zeros(self.n)

    def control(self) -> np.ndarray:
        t = self.data.time
        q, qd = self._qpos[self._qsel], self._qvel[self._dsel]      # views: used before the step only
        q_ref, qd_ref = self.reference_at(t)
        tau = self.feedforward_at(t) + self.kp * (q_ref - q) + self.kd * (qd_ref - qd)
        me = self.max_effort
        return np.minimum(np.maximum(tau, -me), me)                 # np.clip's definition, without its wrapper

    def step(self, nsteps: int = 1) -> None:
        """Advance ``nsteps`` physics steps, recomputing τ before each."""
        d, mj = self.data, self.sim.mj
        warn = self._badqacc
        bad = warn.number
        qpos, qvel, qfrc = self._qpos, self._qvel, self._qfrc
        for _ in range(int(nsteps)):
            tau = self.control()
            net = tau if self._offset is None else tau - self._offset
            if self._all_dofs:
                qfrc[:] = net
            else:
                qfrc[:] = 0.0
                qfrc[self.sim.dof_adr] = net
            t_next = d.time + self._timestep
            mujoco.mj_step(mj, d)
            self.applied = tau
            # MuJoCo resets the state itself when it blows up, its clock to 0 with it; say so instead
            # of carrying on, with the clock where the step took it (the sim's time never goes back)
            if warn.number != bad or not (np.isfinite(qpos).all() and np.isfinite(qvel).all()):
                d.time = t_next
                raise FloatingPointError("the simulation diverged; lower the gains or the timestep")

    def reset(self, q0, qd0=None) -> None:
        """Put the arm at (q0, qd0), reference held there, no feed-forward, MuJoCo warnings cleared;
        the sim's clock goes on from where it is."""
        q0 = _finite("q0", q0, self.n)
        qd0 = np.zeros(self.n) if qd0 is None else _finite("qd0", qd0, self.n)
        t = self.time
        mujoco.mj_resetData(self.sim.mj, self.data)
        self.data.time = t
        self.sim.set_state(self.data, q0, qd0)
        self.ref = (q0.copy(), np.zeros(self.n), np.zeros(self.n), t)
        self.ff, self.ff_time = np.zeros(self.n), -np.inf

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(q, q̇) now, copies in model order."""
        return self._qpos[self._qsel].copy(), self._qvel[self._dsel].copy()

    def tracking_error(self, state=None) -> tuple[np.ndarray, np.ndarray]:
        """(q_ref − q, q̇_ref − q̇) now; ``state``: (q, q̇) now when the caller has it already."""
        q, qd = self.state() if state is None else state
        q_ref, qd_ref = self.reference_at(self.data.time)
        return q_ref - q, qd_ref - qd


def _as_slice(adr):
    """An index array of consecutive addresses as the equivalent slice (a view, no copy); else itself."""
    adr = np.asarray(adr)
    if adr.size and np.array_equal(adr, np.arange(adr[0], adr[0] + adr.size)):
        return slice(int(adr[0]), int(adr[0]) + adr.size)
    return adr


def default_gains(sim: SimModel, data, bandwidth: float, damping_ratio: float):
    """PD gains giving each joint, alone, a critically damped (ζ = damping_ratio) response of
    ``bandwidth`` Hz: Kp = M_ii ω², Kd = 2 ζ ω M_ii, with M_ii MuJoCo's mass-matrix diagonal at the
    current posture (so the light wrist joints get light gains and the explicit step stays stable)."""
    M = np.zeros((sim.mj.nv, sim.mj.nv))
    mujoco.mj_fullM(sim.mj, data, M)
    mii = np.diag(M)[sim.dof_adr]
    w = 2 * np.pi * bandwidth
    return mii * w * w, 2 * damping_ratio * w * mii


def _finite(name, x, n):
    a = np.asarray(x, dtype=float).ravel()
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be {n} finite numbers, got {x!r}")
    return a
