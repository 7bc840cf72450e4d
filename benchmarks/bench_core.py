"""Speed of the dynamics core, as ratios against Pinocchio measured in the same process.

    .venv/bin/python benchmarks/bench_core.py [--quick]

1. One state, all three parts (inertial, Coriolis/centripetal, gravity) and the total, against
   Pinocchio's three-way split from Python (rnea, nonLinearEffects, computeGeneralizedGravity):
   ``split_torques`` (arrays, checked), ``OneState.split`` (the node's call, floats) and the
   kernel alone; the same for the total alone (``inverse_dynamics``, ``OneState.total``, kernel)
   against ``pin.rnea``. Blocks of each alternate with blocks of Pinocchio's, so both see the same
   machine load; the figure is the median over blocks of the per-block ratio, and OneState's
   overhead over the kernel the median of the per-block differences.
2. A batch of 10⁶ states: ``split_torques`` on (N, 6) arrays (vectorised, chunked) against a Python
   loop over Pinocchio's split (timed on a subset, per state), and the peak memory the batch adds
   beyond its inputs and outputs.
3. Table 1's analogue: the report's Lagrange-Euler terms, case I and II.
Writes benchmarks/results/core.json.
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ledyn_ros.analysis.paper import table1_timing  # noqa: E402
from ledyn_ros.dynamics import OneState, inverse_dynamics, load_model, split_torques  # noqa: E402
from ledyn_ros.dynamics.newton_euler import kernels  # noqa: E402
from ledyn_ros.dynamics.urdf_export import to_urdf  # noqa: E402


def pin_setup(model):
    pm = pin.buildModelFromXML(to_urdf(model))
    pm.gravity.linear[:] = model.gravity
    return pm, pm.createData()


def pin_split(pm, pd, q, qd, qdd):
    G = pin.computeGeneralizedGravity(pm, pd, q)
    nle = pin.nonLinearEffects(pm, pd, q, qd)
    tau = pin.rnea(pm, pd, q, qd, qdd)
    return tau - nle, nle - G, G, tau


def per_call(fn, n):
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n


def single_state(arm, blocks, calls, total_only=False, python_kernels=False):
    """Ours against Pinocchio for one state: the public array call (``split_torques`` /
    ``inverse_dynamics``, which check their inputs), the node's call (``OneState``, from floats)
    and the kernel alone (the compiled function on a prepared argument tuple), each block of each
    alternating with a block of Pinocchio's. ``python_kernels``: the kernels evaluated by CPython
    (as with LEDYN_JIT=off or without numba) instead of numba's machine code."""
    model = load_model(arm)
    one = OneState(model)
    status = one.compile()
    k = kernels(model)
    saved = k.split.one, k.total.one
    if python_kernels:
        k.split.one, k.total.one = k.split.scalar, k.total.scalar
        status = "python"
    pm, pd = pin_setup(model)
    rng = np.random.default_rng(1)
    q, qd, qdd = rng.uniform(-1, 1, size=(3, model.n))
    ql, qdl, qddl = q.tolist(), qd.tolist(), qdd.tolist()
    args = (*ql, *qdl, *qddl, *k.payload)
    if total_only:                                        # the total alone: one RNEA pass each
        kern = k.total
        ours = {"array call": lambda: inverse_dynamics(model, q, qd, qdd),
                "OneState": lambda: one.total(ql, qdl, qddl),
                "kernel": lambda: kern.one(*args)}
        theirs = lambda: pin.rnea(pm, pd, q, qd, qdd)        # noqa: E731
    else:
        kern = k.split
        ours = {"array call": lambda: split_torques(model, q, qd, qdd),
                "OneState": lambda: one.split(ql, qdl, qddl),
                "kernel": lambda: kern.one(*args)}
        theirs = lambda: pin_split(pm, pd, q, qd, qdd)      # noqa: E731
    theirs()
    for fn in ours.values():
        fn()
    t_pin, t_ours, ratios, overhead = [], {c: [] for c in ours}, {c: [] for c in ours}, []
    for _ in range(blocks):
        for c, fn in ours.items():
            a = per_call(theirs, calls)
            b = per_call(fn, calls)
            t_pin.append(a)
            t_ours[c].append(b)
            ratios[c].append(b / a)
        overhead.append(t_ours["OneState"][-1] - t_ours["kernel"][-1])
    k.split.one, k.total.one = saved
    med = statistics.median
    return {"arm": arm, "what": "total" if total_only else "split", "kernels": status,
            "pinocchio_us": med(t_pin) * 1e6,
            "ours_us": {c: med(t) * 1e6 for c, t in t_ours.items()},
            "ratio": {c: med(r) for c, r in ratios.items()},
            "onestate_overhead_us": med(overhead) * 1e6}


def batch(arm, N, loop_n):
    model = load_model(arm)
    pm, pd = pin_setup(model)
    rng = np.random.default_rng(2)
    Q, QD, QDD = rng.uniform(-1, 1, size=(3, N, model.n))
    split_torques(model, Q[:10], QD[:10], QDD[:10])
    t_loop = []
    t_batch = []
    for _ in range(3):                                   # alternate, keep the best of each
        t0 = time.perf_counter()
        for k in range(loop_n):
            pin_split(pm, pd, Q[k], QD[k], QDD[k])
        t_loop.append((time.perf_counter() - t0) / loop_n)
        t0 = time.perf_counter()
        out = split_torques(model, Q, QD, QDD)
        t_batch.append((time.perf_counter() - t0) / N)
        del out
    # memory: what the call allocates beyond its four (N, n) outputs
    tracemalloc.start()
    out = split_torques(model, Q, QD, QDD)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    outputs = 4 * out.total.nbytes
    del out
    return {"arm": arm, "N": N, "ours_us_per_state": min(t_batch) * 1e6,
            "pinocchio_loop_us_per_state": min(t_loop) * 1e6, "speedup": min(t_loop) / min(t_batch),
            "peak_alloc_MB": peak / 2 ** 20, "outputs_MB": outputs / 2 ** 20,
            "scratch_MB": (peak - outputs) / 2 ** 20}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    args = ap.parse_args()
    blocks, calls, N, loop_n = (5, 500, 20_000, 2_000) if args.quick else (15, 2_000, 1_000_000, 20_000)
    res = {"python": platform.python_version(), "numpy": np.__version__, "pinocchio": pin.__version__,
           "single": [], "batch": []}
    res["single_total"] = []
    for title, key, total_only in (("all three parts + total, against Pinocchio's three calls", "single", False),
                                   ("the total alone, against pin.rnea", "single_total", True)):
        print(f"One state, {title} (µs, and ratio to Pinocchio: medians of alternating blocks)")
        print(f"{'arm':10s} {'kernels':8s} {'pin':>6s} {'array call':>16s} {'OneState':>16s} {'kernel':>16s} "
              f"{'OneState-kernel':>16s}")
        for arm in ("puma560", "stanford"):
            for python_kernels in (False, True):
                r = single_state(arm, blocks, calls, total_only=total_only, python_kernels=python_kernels)
                res[key].append(r)
                cols = " ".join(f"{r['ours_us'][c]:7.2f} ({r['ratio'][c]:5.2f}x)" for c in r["ours_us"])
                print(f"{arm:10s} {'python' if python_kernels else 'numba':8s} {r['pinocchio_us']:6.2f} {cols} "
                      f"{r['onestate_overhead_us']:16.2f}")
    print(f"\nBatch of {N} states vs a Python loop over Pinocchio's split")
    print(f"{'arm':10s} {'ours µs/st':>11s} {'pin loop':>9s} {'speedup':>8s} {'scratch MB':>11s} {'outputs MB':>11s}")
    for arm in ("puma560", "stanford"):
        r = batch(arm, N, loop_n)
        res["batch"].append(r)
        print(f"{arm:10s} {r['ours_us_per_state']:11.3f} {r['pinocchio_loop_us_per_state']:9.3f} "
              f"{r['speedup']:8.2f} {r['scratch_MB']:11.1f} {r['outputs_MB']:11.1f}")
    t = table1_timing(repeats=500 if args.quick else 3000)
    res["table1"] = t
    print("\nTable 1 analogue (Stanford, one state): "
          f"I {t['I'] * 1e6:.1f} µs, II {t['II'] * 1e6:.1f} µs, II/I {t['II'] / t['I']:.2f} "
          f"(report: 0.208 s, 0.147 s, 0.71); compiled NE split {t['NE'] * 1e6:.1f} µs")
    out = Path(__file__).resolve().parent / "results" / ("core_quick.json" if args.quick else "core.json")
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
