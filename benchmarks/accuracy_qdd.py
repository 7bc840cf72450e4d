#!/usr/bin/env python3
"""q̈ estimates against the exact q̈ of a known trajectory: the offline (non-causal) methods of
``ledyn_tables`` beside the node's causal backward difference. Accuracy, not speed.

    .venv/bin/python benchmarks/accuracy_qdd.py [--rate 1000] [--seconds 10]

The trajectory: q = sin(2π·0.7 t) at ``--rate`` Hz with ±50 µs stamp jitter; q̈ estimated from
q̇ (exact, then with Gaussian noise σ = 1e-3 rad/s) and from q alone (exact, then with noise
σ = 1e-6 rad). Prints the RMS error of each method (rad/s²) and writes
``benchmarks/results/accuracy_qdd.json``.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ledyn_ros.analysis import acceleration

CASES = (("backward", None), ("central", None), ("savgol", 11), ("savgol", 21))


def rms_errors(rate: float, seconds: float, seed: int = 7) -> dict:
    rng = np.random.default_rng(seed)
    N = int(rate * seconds)
    dt_ns = int(1e9 / rate)
    t = (np.arange(N) * dt_ns + rng.integers(-50_000, 50_000, N)).astype(np.int64)
    w = 2 * np.pi * 0.7
    ts = t * 1e-9
    q, qd, qdd = np.sin(w * ts)[:, None], (w * np.cos(w * ts))[:, None], (-w * w * np.sin(w * ts))[:, None]
    noise_qd = 1e-3 * rng.standard_normal(qd.shape)
    noise_q = 1e-6 * rng.standard_normal(q.shape)
    out = {}
    for method, window in CASES:
        b, f = acceleration.lookbehind(method, window), acceleration.lookahead(method, window)
        ref = qdd[b:N - f]
        label = method + (f" {window}" if window else "")
        row = {}
        for name, pos, vel in (("from q̇", q, qd), ("from q̇, noise 1e-3 rad/s", q, qd + noise_qd),
                               ("from q", q, None), ("from q, noise 1e-6 rad", q + noise_q, None)):
            if vel is None and method == "backward":
                continue
            _, est = acceleration.estimate(t, pos, vel, method, window)
            row[name] = float(np.sqrt(np.mean((est - ref) ** 2)))
        out[label] = row
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    a = ap.parse_args()
    res = rms_errors(a.rate, a.seconds)
    cols = ["from q̇", "from q̇, noise 1e-3 rad/s", "from q", "from q, noise 1e-6 rad"]
    print(f"RMS error of q̈ (rad/s²), sinusoid 0.7 Hz, {a.rate:g} Hz, {a.seconds:g} s, ±50 µs jitter")
    print("method".ljust(12) + "".join(c.rjust(28) for c in cols))
    for label, row in res.items():
        print(label.ljust(12) + "".join((f"{row[c]:.3g}" if c in row else "-").rjust(28) for c in cols))
    path = Path(__file__).resolve().parent / "results" / "accuracy_qdd.json"
    path.write_text(json.dumps({"rate_hz": a.rate, "seconds": a.seconds, "rms_rad_s2": res}, indent=2,
                               ensure_ascii=False) + "\n")
    print(f"results: {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
