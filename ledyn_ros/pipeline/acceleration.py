"""The node's causal q̈ estimate (:class:`AccelerationEstimator`): the one estimator of a
state's acceleration from joint_states, used by the node and by every analysis that stands for
it. (``ledyn_ros.analysis.acceleration`` holds the offline, non-causal fits.) ROS-free."""
from __future__ import annotations

import math


class AccelerationEstimator:
    """q̈ from joint_states: velocities differenced over stamps, with an optional first-order low-pass.

    ``estimate(t_ns, qd)`` returns ``(qdd, estimated, pending)`` without changing the estimator;
    ``commit(pending)`` makes that sample the previous one, so a sample rejected after its estimate
    (torques that overflow) never enters it. ``update`` is both at once. qdd is a list of floats
    (qd: any sequence of floats; plain floats because for six joints they are cheaper than numpy).
    The first sample, and the first after a gap longer than ``max_dt`` seconds (0: no limit), a
    ``reset()`` or an estimate asked with ``restart=True``, has no previous velocity: it gives
    q̈ = 0 with ``estimated = False``. The low-pass (``cutoff_hz`` > 0) is
    y_k = y_{k-1} + α (x_k - y_{k-1}), α = dt / (dt + 1/(2π f_c)), started at the first difference.
    Stamps must increase (the session rejects those that do not before calling this).
    """

    def __init__(self, n: int, cutoff_hz: float = 0.0, max_dt: float = 0.0):
        self.n = n
        self.cutoff_hz = float(cutoff_hz)
        self.max_dt = float(max_dt)
        self.reset()

    def reset(self):
        self._t = None
        self._qd = None
        self._y = None

    def estimate(self, t_ns: int, qd, restart: bool = False) -> tuple[list, bool, tuple]:
        qd = qd.tolist() if hasattr(qd, "tolist") else list(qd)
        prev_t, prev_qd = (None, None) if restart else (self._t, self._qd)
        if prev_t is None:
            return [0.0] * self.n, False, (t_ns, qd, None)
        dt = (t_ns - prev_t) * 1e-9
        if dt <= 0.0 or (self.max_dt > 0.0 and dt > self.max_dt):
            return [0.0] * self.n, False, (t_ns, qd, None)
        raw = [(a - b) / dt for a, b in zip(qd, prev_qd)]
        if self.cutoff_hz <= 0.0 or self._y is None:
            y = raw
        else:
            alpha = dt / (dt + 1.0 / (2.0 * math.pi * self.cutoff_hz))
            y = [y + alpha * (x - y) for x, y in zip(raw, self._y)]
        return y, True, (t_ns, qd, y)

    def commit(self, pending: tuple):
        self._t, self._qd, self._y = pending

    def update(self, t_ns: int, qd) -> tuple[list, bool]:
        qdd, estimated, pending = self.estimate(t_ns, qd)
        self.commit(pending)
        return qdd, estimated
