"""Speed of real robot descriptions, as ratios against Pinocchio measured in the same process.

    .venv/bin/python benchmarks/bench_trees.py [--quick]

Two descriptions of the pinned example-robot-data wheel:

- a 7-DOF arm: Franka Panda from panda_link0 to panda_hand_tcp (the fingers folded into the hand);
- a 20-joint tree: PR2, the whole tree below its root (torso, head, two arms, grippers, casters:
  20 coordinates, 30 moving joints with the 10 mimic joints of the grippers).

Pinocchio loads the same text with ``buildModelFromXML`` (for the tree with ``mimic=True``: its own
mimic joints, so both compute the same 20 torques) and, for the arm, ``buildReducedModel`` with the
fingers locked.
One state: ``split_torques`` (three parts and total) against Pinocchio's rnea + nonLinearEffects +
computeGeneralizedGravity, and ``inverse_dynamics`` against ``pin.rnea``, and the same two through
``OneState`` (floats in, the node's call), in alternating blocks; the figure is the median of the
per-block ratios. Batch: ``split_torques`` on (N, n) arrays against a
Python loop over Pinocchio's three calls (per state, medians of 5 alternating rounds). The results
agree (checked here before timing, 1e-9 relative). Writes benchmarks/results/trees.json.
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ledyn_ros.dynamics import OneState, inverse_dynamics, load_model, split_torques  # noqa: E402
from ledyn_ros.dynamics.errors import ModelWarning  # noqa: E402
from peers import ROBOTS, per_call, pin_split, pin_state  # noqa: E402  (the same peer calls and timer as bench_core's)

CASES = {
    "panda arm (7 joints, fingers folded)": ("panda_description/urdf/panda.urdf", "panda_hand_tcp"),
    "pr2 tree (20 joints, 30 with mimic)": ("pr2_description/urdf/pr2.urdf", None),
}


def setup(rel, tip):
    text = (ROBOTS / rel).read_text()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ModelWarning)
        model = load_model(text, tip=tip)
    pm = pin.buildModelFromXML(text, mimic=model.mimic is not None)    # its own mimic joints where needed
    held = [j for j in range(1, pm.njoints) if pm.names[j] not in model.joint_names
            and pm.names[j] in model.locked]
    if held:
        pm = pin.buildReducedModel(pm, held, pin.neutral(pm))
    names = [pm.names[j] for j in range(1, pm.njoints) if pm.joints[j].nv == 1]
    assert sorted(names) == sorted(model.joint_names), (names, model.joint_names)
    return model, pm, pm.createData()


def check(model, pm, pd, rng):
    q, qd, qdd = rng.uniform(-1, 1, size=(3, model.n))
    qp, v, a, order = pin_state(model, pm, q, qd, qdd)
    ref = pin_split(pm, pd, qp, v, a)
    ours = split_torques(model, q, qd, qdd)
    for part, r in zip(("inertial", "coriolis", "gravity", "total"), ref):
        r = np.asarray(r)[order]
        err = np.abs(getattr(ours, part) - r).max() / max(np.abs(r).max(), 1e-300)
        assert err < 1e-9, (part, err)


def single(model, pm, pd, blocks, calls, what):
    rng = np.random.default_rng(1)
    q, qd, qdd = rng.uniform(-1, 1, size=(3, model.n))
    qp, v, a, _ = pin_state(model, pm, q, qd, qdd)
    one, fl = OneState(model), (q.tolist(), qd.tolist(), qdd.tolist())
    ours, theirs = {
        "split": (lambda: split_torques(model, q, qd, qdd), lambda: pin_split(pm, pd, qp, v, a)),
        "total": (lambda: inverse_dynamics(model, q, qd, qdd), lambda: pin.rnea(pm, pd, qp, v, a)),
        "OneState.split": (lambda: one.split(*fl), lambda: pin_split(pm, pd, qp, v, a)),
        "OneState.total": (lambda: one.total(*fl), lambda: pin.rnea(pm, pd, qp, v, a)),
    }[what]
    ours(), theirs()
    t_ours, t_pin, ratios = [], [], []
    for _ in range(blocks):
        t_pin.append(per_call(theirs, calls))
        t_ours.append(per_call(ours, calls))
        ratios.append(t_ours[-1] / t_pin[-1])
    return {"what": what, "ours_us": statistics.median(t_ours) * 1e6,
            "pinocchio_us": statistics.median(t_pin) * 1e6, "ratio": statistics.median(ratios)}


def batch(model, pm, pd, N, loop_n, rounds=5):
    """``split_torques`` over N states (the compiled batch for N >= jit.AUTO_BATCH) against a Python
    loop over Pinocchio's three calls (per state, over ``loop_n`` states), in alternating rounds;
    medians of the per-round ratios, every round and its load average kept."""
    rng = np.random.default_rng(2)
    Q, QD, QDD = rng.uniform(-1, 1, size=(3, N, model.n))
    states = [pin_state(model, pm, Q[k], QD[k], QDD[k])[:3] for k in range(loop_n)]
    split_torques(model, Q, QD, QDD)                      # compiles (or loads) the batch kernel
    t_loop, t_batch, loads = [], [], []
    for _ in range(rounds):
        loads.append(float(Path("/proc/loadavg").read_text().split()[0]))
        t0 = time.perf_counter()
        for qp, v, a in states:
            pin_split(pm, pd, qp, v, a)
        t_loop.append((time.perf_counter() - t0) / loop_n)
        t0 = time.perf_counter()
        split_torques(model, Q, QD, QDD)
        t_batch.append((time.perf_counter() - t0) / N)
    med = statistics.median
    return {"N": N, "ours_us_per_state": med(t_batch) * 1e6, "pinocchio_loop_us_per_state": med(t_loop) * 1e6,
            "speedup": med([a / b for a, b in zip(t_loop, t_batch)]), "loadavg": loads,
            "rounds": {"ours_us": [t * 1e6 for t in t_batch], "pinocchio_loop_us": [t * 1e6 for t in t_loop]}}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    args = ap.parse_args()
    blocks, calls, N, loop_n = (5, 300, 20_000, 2_000) if args.quick else (15, 2_000, 200_000, 20_000)
    res = {"python": platform.python_version(), "numpy": np.__version__, "pinocchio": pin.__version__,
           "robots": []}
    print(f"{'robot':38s} {'call':14s} {'ours µs':>9s} {'pin µs':>9s} {'ours/pin':>9s}")
    for title, (rel, tip) in CASES.items():
        model, pm, pd = setup(rel, tip)
        check(model, pm, pd, np.random.default_rng(0))
        status = OneState(model).compile()
        entry = {"robot": title, "description": rel, "tip": tip, "n": model.n, "bodies": len(model.joints),
                 "kernels": status, "single": [], "batch": None}
        for what in ("split", "total", "OneState.split", "OneState.total"):
            r = single(model, pm, pd, blocks, calls, what)
            entry["single"].append(r)
            print(f"{title:38s} {r['what']:14s} {r['ours_us']:9.2f} {r['pinocchio_us']:9.2f} {r['ratio']:9.2f}")
        b = entry["batch"] = batch(model, pm, pd, N, loop_n)
        print(f"{title:38s} {'batch':14s} {b['ours_us_per_state']:9.3f} {b['pinocchio_loop_us_per_state']:9.3f} "
              f"{1 / b['speedup']:9.2f}   (per state, N = {N}; Pinocchio: a Python loop)")
        res["robots"].append(entry)
    out = Path(__file__).resolve().parent / "results" / ("trees_quick.json" if args.quick else "trees.json")
    out.write_text(json.dumps(res, indent=2) + "\n")
    print(f"\nwrote {out}")


if __name__ == "__main__":
    main()
