"""Smooth reference trajectories for the simulated arm (pure numpy).

``SinusoidTrajectory``: per joint  q_i(t) = home_i + A_i · r(t) · sin(θ_i(t)),  θ_i' = 2π f_i · s,
where s is the speed scale and r(t) a quintic ramp from 0 to 1 over ``ramp_time`` (so position,
velocity and acceleration all start at home / 0 / 0 and stay continuous); with a ``duration`` it
ramps back down over the last ``ramp_time`` and rests at home from then on. q̇ and q̈ are exact
derivatives. A speed change keeps θ continuous (q stays continuous; q̇ and q̈ jump with s, as they
must). Amplitudes are clipped so that home ± A stays within the joint limits (with a margin).
Prismatic joints are in metres.
"""
from __future__ import annotations

import numpy as np

DEFAULT_FREQ = (0.20, 0.26, 0.32, 0.38, 0.44, 0.50)   # Hz at speed scale 1, joint i: DEFAULT_FREQ[i % 6]
DEFAULT_AMPLITUDE_REVOLUTE = 0.5                   # rad
DEFAULT_AMPLITUDE_PRISMATIC = 0.1                  # m
LIMIT_MARGIN = 0.9                                 # use at most 90 % of the room to the nearer limit


def _per_joint(name, value, n, default):
    if value is None or (np.ndim(value) == 1 and len(value) == 0):
        return np.array(default, dtype=float)
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be one finite number or {n} of them, got {value!r}")
    return a


def default_home(robot) -> np.ndarray:
    """A posture inside the limits: mid-range where both limits are finite, else 0 (or 0.5 inside a
    single finite limit). The sim arm starts here and the trajectories swing about it."""
    lower = np.array([j.lower for j in robot.joints], dtype=float)
    upper = np.array([j.upper for j in robot.joints], dtype=float)
    lo_f, up_f = np.isfinite(lower), np.isfinite(upper)
    lo0, up0 = np.where(lo_f, lower, 0.0), np.where(up_f, upper, 0.0)
    mid = np.where(lo_f & up_f, 0.5 * (lo0 + up0), 0.0)
    mid = np.where(lo_f & ~up_f, np.maximum(lo0 + 0.5, 0.0), mid)
    return np.where(~lo_f & up_f, np.minimum(up0 - 0.5, 0.0), mid)


class SinusoidTrajectory:
    """Per-joint sinusoids about a home posture, within the joint limits of ``robot``."""

    def __init__(self, robot, *, home=None, amplitude=None, frequency=None, phase=None,
                 speed_scale: float = 1.0, ramp_time: float = 1.0, duration: float | None = None):
        n = robot.n
        self.n = n
        lower = np.array([j.lower for j in robot.joints], dtype=float)
        upper = np.array([j.upper for j in robot.joints], dtype=float)
        prismatic = np.array([j.prismatic for j in robot.joints], dtype=bool)
        self.home = _per_joint("home", home, n, default_home(robot))
        if np.any(self.home < lower) or np.any(self.home > upper):
            raise ValueError(f"home {self.home.tolist()} is outside the joint limits")
        default_amp = np.where(prismatic, DEFAULT_AMPLITUDE_PRISMATIC, DEFAULT_AMPLITUDE_REVOLUTE)
        amp = np.abs(_per_joint("amplitude", amplitude, n, default_amp))
        room = LIMIT_MARGIN * np.minimum(self.home - lower, upper - self.home)
        self.amplitude = np.minimum(amp, room)
        self.frequency = _per_joint("frequency", frequency, n, [DEFAULT_FREQ[i % 6] for i in range(n)])
        self.phase0 = _per_joint("phase", phase, n, np.zeros(n))
        if not (np.isfinite(ramp_time) and ramp_time >= 0):
            raise ValueError(f"ramp_time must be >= 0, got {ramp_time}")
        self.ramp_time = float(ramp_time)
        if duration is not None and not (np.isfinite(duration) and duration >= 2 * self.ramp_time):
            raise ValueError(f"duration must be >= 2 ramp_time ({2 * self.ramp_time} s), got {duration}")
        self.duration = None if duration is None else float(duration)
        self._anchor_t = 0.0
        self._anchor_theta = self.phase0.copy()
        self.speed_scale = 0.0
        self.set_speed_scale(speed_scale, 0.0)

    def set_speed_scale(self, s: float, t: float) -> None:
        """From time ``t`` on, run at speed scale ``s`` (θ stays continuous at ``t``)."""
        if not (np.isfinite(s) and s >= 0):
            raise ValueError(f"speed_scale must be a finite number >= 0, got {s}")
        self._anchor_theta = self._theta(t)
        self._anchor_t = float(t)
        self.speed_scale = float(s)

    def _theta(self, t):
        return self._anchor_theta + 2 * np.pi * self.frequency * self.speed_scale * (t - self._anchor_t)

    def _ramp(self, t):
        """Envelope r and its derivatives: fade in over ramp_time, and out before ``duration``."""
        a, a1, a2 = self._fade(t)
        if self.duration is None:
            return a, a1, a2
        b, b1, b2 = self._fade(self.duration - t)      # d/dt of b(D - t) flips the odd derivatives
        return a * b, a1 * b - a * b1, a2 * b - 2 * a1 * b1 + a * b2

    def _fade(self, t):
        if self.ramp_time == 0:
            return 1.0, 0.0, 0.0
        x = float(np.clip(t / self.ramp_time, 0.0, 1.0))
        T = self.ramp_time
        r = x ** 3 * (10 - 15 * x + 6 * x * x)
        if x <= 0.0 or x >= 1.0:
            return r, 0.0, 0.0
        r1 = 30 * x * x * (1 - x) ** 2 / T
        r2 = 60 * x * (1 - x) * (1 - 2 * x) / T ** 2
        return r, r1, r2

    def sample(self, t: float):
        """(q, qd, qdd) at time ``t`` (s since the start)."""
        th = self._theta(t)
        w = 2 * np.pi * self.frequency * self.speed_scale
        r, r1, r2 = self._ramp(t)
        s, c = np.sin(th), np.cos(th)
        A = self.amplitude
        q = self.home + A * r * s
        qd = A * (r1 * s + r * w * c)
        qdd = A * (r2 * s + 2 * r1 * w * c - r * w * w * s)
        return q, qd, qdd

    def peak_velocity(self) -> np.ndarray:
        """Per joint, the largest |q̇| once the ramp is over."""
        return self.amplitude * 2 * np.pi * self.frequency * self.speed_scale


class ExcitationError(ValueError):
    """An excitation file that cannot be used (the message names the file and what is wrong)."""


class ExcitationTrajectory:
    """The Fourier excitation of a file ``python -m ledyn_ros.identify.excitation`` wrote (issue 24,
    item 6): its ``joint_names`` and ``FourierTrajectory`` coefficients, in ``robot``'s joint order
    (the file's joints matched by name; every one of the model's joints must be there, and no
    other). ``sample(t)`` is ``FourierTrajectory.at([t])`` in model order: the points the
    optimisation chose, without a ramp, periodic in ``period``."""

    def __init__(self, robot, data: dict, source: str = "excitation file"):
        from ledyn_ros.identify.excitation import FourierTrajectory
        if not isinstance(data, dict):
            raise ExcitationError(f"{source}: expected a mapping with joint_names, period, q0, a, b; "
                                  f"got {type(data).__name__}")
        missing = [k for k in ("joint_names", "period", "q0", "a", "b") if k not in data]
        if missing:
            raise ExcitationError(f"{source}: missing {', '.join(missing)} (not written by "
                                  f"python -m ledyn_ros.identify.excitation?)")
        names = data["joint_names"]
        if not isinstance(names, list) or not all(isinstance(s, str) for s in names):
            raise ExcitationError(f"{source}: joint_names must be a list of names, got {names!r}")
        model_names = list(robot.joint_names)
        if sorted(names) != sorted(model_names) or len(set(names)) != len(names):
            raise ExcitationError(
                f"{source}: its joints {names} do not match the model {robot.name}'s {model_names} "
                f"(missing: {sorted(set(model_names) - set(names))}, not in the model: "
                f"{sorted(set(names) - set(model_names))})")
        try:
            traj = FourierTrajectory.from_dict(data)
        except (TypeError, ValueError) as exc:
            raise ExcitationError(f"{source}: coefficients: {exc}") from None
        n = len(names)
        if traj.q0.shape != (n,) or traj.a.ndim != 2 or traj.a.shape[0] != n or traj.b.shape != traj.a.shape \
                or traj.a.shape[1] < 1:
            raise ExcitationError(f"{source}: q0 must have {n} numbers and a, b {n} rows of as many "
                                  f"harmonics, got shapes {traj.q0.shape}, {traj.a.shape}, {traj.b.shape}")
        if not (np.isfinite(traj.period) and traj.period > 0):
            raise ExcitationError(f"{source}: period must be a positive number of seconds, got {traj.period!r}")
        if not all(np.all(np.isfinite(x)) for x in (traj.q0, traj.a, traj.b)):
            raise ExcitationError(f"{source}: q0, a and b must be finite")
        order = [names.index(nm) for nm in model_names]
        self.fourier = FourierTrajectory(traj.period, traj.q0[order], traj.a[order], traj.b[order])
        self.n, self.period, self.source = n, traj.period, source
        q, qd, _ = self.fourier.at(np.linspace(0.0, traj.period, 400, endpoint=False))
        lower = np.array([j.lower for j in robot.joints], dtype=float)
        upper = np.array([j.upper for j in robot.joints], dtype=float)
        out = np.flatnonzero(np.any(q < lower, axis=0) | np.any(q > upper, axis=0))
        if out.size:
            raise ExcitationError(f"{source}: the trajectory leaves the joint limits of "
                                  f"{', '.join(model_names[i] for i in out)}")
        self._peak = np.max(np.abs(qd), axis=0)

    @classmethod
    def from_file(cls, robot, path: str) -> "ExcitationTrajectory":
        """Read ``path`` (YAML); raises ExcitationError naming the file and what is wrong."""
        import yaml
        try:
            with open(path, encoding="utf-8") as f:
                data = yaml.safe_load(f)
        except (OSError, UnicodeDecodeError, yaml.YAMLError) as exc:
            raise ExcitationError(f"{path}: cannot read: {exc}") from None
        return cls(robot, data, source=str(path))

    def sample(self, t: float):
        """(q, q̇, q̈) at time ``t`` (s since the start), each (n,), in model order."""
        q, qd, qdd = self.fourier.at(np.array([t], dtype=float))
        return q[0], qd[0], qdd[0]

    def peak_velocity(self) -> np.ndarray:
        """Per joint, the largest |q̇| over one period (400 points)."""
        return self._peak
