"""Synthetic joint states with effort, for the payload estimator's tests, benchmark and docs: a
smooth excited motion (two sinusoids per joint), the torques the core computes for a payload that is
picked up and put down (``inverse_dynamics`` of the model carrying it), torque and velocity noise.
ROS-free; the stamps are integer nanoseconds."""
from __future__ import annotations

import numpy as np

from ledyn_ros.dynamics import inverse_dynamics

T0_NS = 1_700_000_000 * 10**9
COM = (0.02, -0.03, 0.08)
INERTIA = np.diag([0.004, 0.005, 0.003])
UR5_HOME = (0.3, -1.2, 1.5, -1.7, -1.4, 0.2)      # a UR5 posture away from its singularities


def home_of(model) -> np.ndarray:
    """Mid-range where a joint has limits narrower than two turns, else 0.3 rad (0.5 m prismatic)."""
    home = np.array([0.5 if j.prismatic else 0.3 for j in model.joints])
    for i, j in enumerate(model.joints):
        if np.isfinite(j.lower) and np.isfinite(j.upper) and j.upper - j.lower < 4 * np.pi:
            home[i] = 0.5 * (j.lower + j.upper)
    return home


def motion(model, seconds: float, rate: float = 1000.0, seed: int = 0, amp: float = 0.6, home=None):
    """(stamps ns, q, q̇, q̈): two sinusoids per joint (0.17-0.7 Hz), random phases, about ``home``."""
    rng = np.random.default_rng(seed)
    N = int(round(seconds * rate))
    t = np.arange(N) / rate
    n = model.n
    home = home_of(model) if home is None else np.asarray(home, dtype=float)
    A = np.where([j.prismatic for j in model.joints], 0.1, amp)
    f = np.stack([0.17 + 0.05 * np.arange(n), 0.41 + 0.06 * np.arange(n)], 1)
    ph = rng.uniform(0, 2 * np.pi, (n, 2))
    q, qd, qdd = np.tile(home, (N, 1)), np.zeros((N, n)), np.zeros((N, n))
    for k, share in enumerate((0.7, 0.3)):
        w, a = 2 * np.pi * f[:, k], A * share
        arg = w * t[:, None] + ph[:, k]
        q += a * np.sin(arg)
        qd += a * w * np.cos(arg)
        qdd -= a * w * w * np.sin(arg)
    return T0_NS + np.round(t * 1e9).astype(np.int64), q, qd, qdd


def stream(model, segments, rate: float = 1000.0, noise: float = 0.3, qd_noise: float = 1e-3, seed: int = 0,
           frame=None, home=None):
    """Joint states over ``segments`` [(seconds, mass, com, inertia about the COM)] (mass 0: nothing held),
    the payload in ``frame``: (stamps, q, q̇ measured, effort measured, true mass per sample)."""
    t, q, qd, qdd = motion(model, sum(s[0] for s in segments), rate, seed, home=home)
    tau = np.empty_like(q)
    truth = np.zeros(len(t))
    k0 = 0
    for seconds, m, c, inertia in segments:
        k1 = min(len(t), k0 + int(round(seconds * rate)))
        arm = model.carrying("rigid_body", m, c, inertia, frame) if m > 0 else model
        tau[k0:k1] = inverse_dynamics(arm, q[k0:k1], qd[k0:k1], qdd[k0:k1])
        truth[k0:k1] = m
        k0 = k1
    rng = np.random.default_rng(seed + 1)
    return (t, q, qd + qd_noise * rng.standard_normal(q.shape), tau + noise * rng.standard_normal(q.shape),
            truth)


def pick_and_place(model, mass: float = 2.0, before: float = 15.0, hold: float = 25.0, after: float = 15.0,
                   **kw):
    """Nothing for ``before`` s, ``mass`` kg at COM, INERTIA for ``hold`` s, nothing for ``after`` s."""
    return stream(model, [(before, 0.0, (0, 0, 0), np.zeros((3, 3))), (hold, mass, COM, INERTIA),
                          (after, 0.0, (0, 0, 0), np.zeros((3, 3)))], **kw)
