"""Excitation trajectories: finite Fourier series optimised for the base regressor's condition number.

    from ledyn_ros.identify.excitation import optimise, FourierTrajectory
    traj, cond = optimise(reg, bp, period=10.0, harmonics=5)      # within the model's joint limits
    q, qd, qdd = traj.at(t)                                        # t (N,) in s -> (N, n) each

Each joint follows a periodic finite Fourier series (Swevers et al. 1997), so that the motion can
be repeated and averaged, starts and ends where it began, and is smooth:

    q_j(t) = q0_j + Σ_{k=1..H} a_jk/(k ω) sin(k ω t) − b_jk/(k ω) cos(k ω t),   ω = 2π/period

Its coefficients are chosen by ``scipy.optimize.minimize`` (SLSQP) to minimise the condition
number of the base regressor W_b stacked over ``samples`` points of one period, each column
scaled by its norm (the unscaled number is reported beside it), subject to the joint position
limits (with a margin), and velocity and acceleration limits (``Limits``) at those points. The
search starts from a seeded random point scaled into the limits, so the result is deterministic.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SEED = 1997


@dataclass(frozen=True)
class FourierTrajectory:
    period: float
    q0: np.ndarray          # (n,)
    a: np.ndarray           # (n, H)
    b: np.ndarray           # (n, H)

    @property
    def harmonics(self) -> int:
        return self.a.shape[1]

    def at(self, t):
        """(q, q̇, q̈), each (N, n), at times t (N,) in s."""
        t = np.asarray(t, dtype=float)
        w = 2 * np.pi / self.period
        k = np.arange(1, self.harmonics + 1)
        arg = w * np.outer(t, k)                      # (N, H)
        s, c = np.sin(arg), np.cos(arg)
        kw = k * w
        q = self.q0 + s @ (self.a / kw).T - c @ (self.b / kw).T
        qd = c @ self.a.T + s @ self.b.T
        qdd = -s @ (self.a * kw).T + c @ (self.b * kw).T
        return q, qd, qdd

    def to_dict(self) -> dict:
        return {"period": self.period, "q0": self.q0.tolist(), "a": self.a.tolist(), "b": self.b.tolist()}

    @classmethod
    def from_dict(cls, d) -> "FourierTrajectory":
        return cls(float(d["period"]), np.asarray(d["q0"], float), np.asarray(d["a"], float),
                   np.asarray(d["b"], float))


@dataclass(frozen=True)
class Limits:
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray


def model_limits(model, velocity=None, acceleration=None, margin: float = 0.1, span: float = np.pi) -> Limits:
    """The model's joint limits shrunk by ``margin`` (a fraction of the range; infinite ranges:
    ±``span``), its velocity limits (or ``velocity``, default 2 rad/s where none), and
    ``acceleration`` (default 5 rad/s²: URDF has no acceleration limits)."""
    coords = [model.joints[i] for i in model.coordinates]
    lo = np.array([j.lower if np.isfinite(j.lower) else -span for j in coords])
    hi = np.array([j.upper if np.isfinite(j.upper) else span for j in coords])
    mid, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * (1.0 - margin)
    v = np.array([min(j.velocity, 2.0) if np.isfinite(j.velocity) else 2.0 for j in coords])
    if velocity is not None:
        v = np.broadcast_to(np.asarray(velocity, float), v.shape).copy()
    acc = np.full(len(coords), 5.0) if acceleration is None else np.broadcast_to(np.asarray(acceleration, float),
                                                                                 (len(coords),)).copy()
    return Limits(mid - half, mid + half, v, acc)


def random_trajectory(model, period: float = 10.0, harmonics: int = 5, limits: Limits | None = None,
                      seed: int = SEED, use: float = 0.9) -> FourierTrajectory:
    """A seeded random Fourier trajectory scaled per joint to ``use`` of its tightest limit
    (position range about the middle, velocity, acceleration): the optimiser's start, and a
    quick excitation without optimising."""
    lim = limits or model_limits(model)
    n, H = model.n, harmonics
    rng = np.random.default_rng(seed)
    mid = 0.5 * (lim.lower + lim.upper)
    a, b = rng.normal(size=(n, H)), rng.normal(size=(n, H))
    raw = FourierTrajectory(float(period), mid, a, b)
    q, qd, qdd = raw.at(np.linspace(0.0, period, 400, endpoint=False))
    f = np.minimum.reduce([0.5 * (lim.upper - lim.lower) / np.maximum(np.abs(q - mid).max(axis=0), 1e-9),
                           lim.velocity / np.maximum(np.abs(qd).max(axis=0), 1e-9),
                           lim.acceleration / np.maximum(np.abs(qdd).max(axis=0), 1e-9)]) * use
    return FourierTrajectory(float(period), mid, a * f[:, None], b * f[:, None])


def condition(reg, bp, traj: FourierTrajectory, samples: int = 100, scaled: bool = True) -> float:
    """cond(W_b) over ``samples`` points of one period (columns scaled to unit norm if ``scaled``)."""
    t = np.linspace(0.0, traj.period, samples, endpoint=False)
    W = bp.reduce(reg.matrix(*traj.at(t))).reshape(-1, bp.rank)
    if scaled:
        nrm = np.linalg.norm(W, axis=0)
        W = W / np.where(nrm > 0, nrm, 1.0)
    s = np.linalg.svd(W, compute_uv=False)
    return float(s[0] / s[-1]) if s[-1] > 0 else float("inf")


def _into_limits(x, motion, unpack, lim, n, H):
    """x with q0 clipped into the position limits and each joint's Fourier coefficients scaled by
    the largest factor ≤ 1 that keeps position, velocity and acceleration within them at the
    sample points."""
    q0, a, b = unpack(x)
    q0 = np.clip(q0, lim.lower, lim.upper)
    y = np.concatenate([q0, a.ravel(), b.ravel()])
    q, qd, qdd = motion(y)
    part = q - q0
    with np.errstate(divide="ignore", invalid="ignore"):
        up = np.where(part > 0, (lim.upper - q0) / part, np.inf).min(axis=0)
        down = np.where(part < 0, (lim.lower - q0) / part, np.inf).min(axis=0)
        fv = lim.velocity / np.abs(qd).max(axis=0)
        fa = lim.acceleration / np.abs(qdd).max(axis=0)
    f = np.minimum.reduce([np.ones(n), up, down, fv, fa]) * (1.0 - 1e-9)
    f = np.where(np.isfinite(f), np.maximum(f, 0.0), 1.0)
    return np.concatenate([q0, (a * f[:, None]).ravel(), (b * f[:, None]).ravel()])


def optimise(reg, bp, period: float = 10.0, harmonics: int = 5, limits: Limits | None = None,
             samples: int = 60, maxiter: int = 60, seed: int = SEED):
    """(trajectory, unscaled condition number) — see the module docstring."""
    from scipy.optimize import minimize
    model = reg.model
    n = model.n
    lim = limits or model_limits(model)
    H = harmonics
    t = np.linspace(0.0, period, samples, endpoint=False)
    w = 2 * np.pi / period
    k = np.arange(1, H + 1)
    arg = w * np.outer(t, k)
    S, C = np.sin(arg), np.cos(arg)
    kw = k * w

    def unpack(x):
        q0 = x[:n]
        a = x[n:n + n * H].reshape(n, H)
        b = x[n + n * H:].reshape(n, H)
        return q0, a, b

    def motion(x):
        q0, a, b = unpack(x)
        q = q0 + S @ (a / kw).T - C @ (b / kw).T
        qd = C @ a.T + S @ b.T
        qdd = -S @ (a * kw).T + C @ (b * kw).T
        return q, qd, qdd

    def objective(x):
        q, qd, qdd = motion(x)
        W = bp.reduce(reg.matrix(q, qd, qdd)).reshape(-1, bp.rank)
        nrm = np.linalg.norm(W, axis=0)
        W = W / np.where(nrm > 0, nrm, 1.0)
        s = np.linalg.svd(W, compute_uv=False)
        return float(np.log(s[0] / max(s[-1], 1e-300)))

    def constraints(x):
        q, qd, qdd = motion(x)
        return np.concatenate([(q - lim.lower).ravel(), (lim.upper - q).ravel(),
                               (lim.velocity - np.abs(qd)).ravel(), (lim.acceleration - np.abs(qdd)).ravel()])

    start = random_trajectory(model, period, harmonics, lim, seed, use=0.5)
    x0 = np.concatenate([start.q0, start.a.ravel(), start.b.ravel()])
    # the constraints are linear in the coefficients: their Jacobian is a constant matrix
    eye = np.eye(x0.size)
    base_c = constraints(np.zeros_like(x0))
    jac = np.stack([constraints(e) - base_c for e in eye], axis=1)
    res = minimize(objective, x0, method="SLSQP",
                   constraints=[{"type": "ineq", "fun": constraints, "jac": lambda x: jac}],
                   options={"maxiter": maxiter, "ftol": 1e-6})
    # SLSQP may stop outside the limits (it is an infeasible-path method): scale each joint's
    # Fourier part back into them, and keep the start if that is no better
    x = _into_limits(res.x, motion, unpack, lim, n, H)
    if objective(x) > objective(x0):
        x = x0
    q0, a, b = unpack(x)
    traj = FourierTrajectory(float(period), q0, a, b)
    return traj, condition(reg, bp, traj, samples=max(samples, 200), scaled=False)


def main(argv=None) -> int:
    """``python -m ledyn_ros.identify.excitation --model M [--tip-link T] --out traj.yaml``: the
    optimised trajectory (YAML of ``FourierTrajectory.to_dict``) and its condition number."""
    import argparse
    import sys

    import yaml
    from .base import base_parameters
    from .model_io import load_for_identification
    from .regressor import Regressor
    ap = argparse.ArgumentParser(prog="python -m ledyn_ros.identify.excitation", description=optimise.__doc__)
    ap.add_argument("--model", required=True)
    ap.add_argument("--root-link")
    ap.add_argument("--tip-link")
    ap.add_argument("--period", type=float, default=10.0)
    ap.add_argument("--harmonics", type=int, default=5)
    ap.add_argument("--velocity", type=float, help="velocity limit, rad/s (default: the model's, at most 2)")
    ap.add_argument("--acceleration", type=float, default=5.0, help="rad/s² (default 5)")
    ap.add_argument("--iterations", type=int, default=60)
    ap.add_argument("--out", required=True, help="write the trajectory (YAML) here")
    args = ap.parse_args(argv)
    try:
        model, _ = load_for_identification(args.model, args.root_link, args.tip_link)
        reg = Regressor(model)
        bp = base_parameters(reg)
        lim = model_limits(model, velocity=args.velocity, acceleration=args.acceleration)
        start = random_trajectory(model, args.period, args.harmonics, lim, use=0.5)
        traj, cond = optimise(reg, bp, args.period, args.harmonics, lim, maxiter=args.iterations)
        import os
        import tempfile
        fd, tmp = tempfile.mkstemp(prefix=".excitation.", dir=os.path.dirname(os.path.abspath(args.out)))
        with os.fdopen(fd, "w") as f:
            yaml.safe_dump({"joint_names": model.joint_names, **traj.to_dict()}, f, sort_keys=False)
        os.replace(tmp, args.out)
    except (OSError, ValueError) as exc:
        print(f"excitation: {exc}", file=sys.stderr)
        return 2
    print(f"condition number of the base regressor: {cond:.4g} (from {condition(reg, bp, start, 200, False):.4g} "
          f"at the start; FIGAROH's UR10 example: 92.7); wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
