#!/usr/bin/env python3
"""joint_states as robots publish them (issue 28), through ``pipeline.assembly`` on synthetic streams.

    scripts/netns-run .venv/bin/python benchmarks/bench_joint_states.py [--rounds 15] [--out FILE]

The issue's goals, on the node's default arm (PUMA 560) and a UR5 (example-robot-data), at 200 Hz
of a smooth motion (q_i = 0.2 + 0.8·sin(w_i t + φ_i), w_i = 2π·0.5·(1 + 0.2 i) rad/s), each layout
fed through the node's ``pipeline.session.Session`` (the assembler, q̇ from positions where not
given, q̈ by the node's ``AccelerationEstimator``, the total by ``OneState``, the node's checks)
and compared with the exact split (``split_torques`` at the true q, q̇, q̈ of each answer's stamp):
  layouts      one message with velocities (today), positions only, two parts under one stamp
               (one positions only), two parts 2 ms apart, three publishers (arm, wrist, a gripper
               the model lacks): answered after the first 5 states (%), answers per state, median
               and p95 of |τ − τ_exact|/|τ_exact| after the first 5;
  quantised    positions only rounded as by a 17- and a 20-bit encoder (2π/2¹⁷, 2π/2²⁰ rad), with
               cut-offs 0, 20 and 40 Hz: what the one filter parameter is for;
  full path    bit for bit: q, q̇ of 2000 full messages (each its own shuffled name order, an
               extra joint) against today's ``JointMatcher`` + ``joint_state_lists`` (mismatches
               must be 0); cost per message of ``JointStateAssembler.add`` against them on 2000
               messages of one stream's fixed layout (the cached index), alternating rounds,
               medians (the ratio is the figure); the same state in two parts beside it.
No timed assertion anywhere; figures taken on a shared machine are said to be so (load average).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ledyn_ros.dynamics import load_model, split_torques
from ledyn_ros.pipeline.assembly import JointStateAssembler
from ledyn_ros.pipeline.session import Config, Sample, Session
from ledyn_ros.pipeline.acceleration import AccelerationEstimator
from ledyn_ros.pipeline.joints import JointMatcher, state_lists


def joint_state_lists(msg, matcher):
    """The node's one-message step before the assembler (pipeline.joints)."""
    return state_lists(msg.name, msg.position, msg.velocity, matcher)

sys.path.insert(0, str(Path(__file__).resolve().parent))
from peers import robot_text  # noqa: E402

MS = 1_000_000
T0 = 1_700_000_000 * 10**9
PERIOD = 5 * MS
N = 2000                                       # 10 s at 200 Hz
SKIP = 5                                       # "after the first few"


def view(names, position, velocity=()):
    p, v = np.array(position, dtype=np.float64), np.array(velocity, dtype=np.float64)
    p.flags.writeable = v.flags.writeable = False
    return SimpleNamespace(name=tuple(names), position=p, velocity=v)


def truth(n, offset_ns=0):
    t_ns = T0 + offset_ns + np.arange(N, dtype=np.int64) * PERIOD
    t = (t_ns - T0) * 1e-9
    w = 2 * np.pi * 0.5 * (1.0 + 0.2 * np.arange(n))
    ph = np.linspace(0.3, 2.5, n)
    a = 0.8
    return (t_ns, 0.2 + a * np.sin(w * t[:, None] + ph), a * w * np.cos(w * t[:, None] + ph),
            -a * w * w * np.sin(w * t[:, None] + ph))


def layout_messages(model, layout, quantum=0.0):
    """(messages, true (t_ns, q, q̇, q̈) by answer stamp) of one layout."""
    names = list(model.joint_names)
    n = model.n
    h = n // 2
    lag = 2 * MS if layout == "two parts 2 ms apart" else 0
    ta, qa, _, _ = truth(n)
    tb, qb, qdb, qddb = truth(n, lag)
    qa_pub = np.round(qa / quantum) * quantum if quantum else qa
    qb_pub = np.round(qb / quantum) * quantum if quantum else qb
    _, _, qda, _ = truth(n)
    msgs = []
    for k in range(N):
        if layout == "one message, velocities":
            msgs.append((int(ta[k]), view(names, qa_pub[k], qda[k])))
        elif layout in ("positions only", "quantised"):
            msgs.append((int(ta[k]), view(names, qa_pub[k])))
        elif layout == "two parts, one stamp":
            msgs.append((int(ta[k]), view(names[:h], qa_pub[k, :h], qda[k, :h])))
            msgs.append((int(ta[k]), view(names[h:], qa_pub[k, h:])))
        elif layout == "two parts 2 ms apart":
            msgs.append((int(ta[k]), view(names[:h], qa_pub[k, :h])))
            msgs.append((int(tb[k]), view(names[h:], qb_pub[k, h:])))
        elif layout == "three publishers":
            msgs.append((int(ta[k]), view(["gripper_finger_joint"], [0.01 * (k % 50)])))
            msgs.append((int(ta[k]), view(names[:h], qa_pub[k, :h], qda[k, :h])))
            msgs.append((int(ta[k]), view(names[h:], qa_pub[k, h:])))
        else:
            raise ValueError(layout)
    return msgs, (tb, qb, qdb, qddb)


def session(model, msgs, cutoff_hz=0.0, refused=None):
    """The node's own ``pipeline.Session`` (the assembler wired in, the node's default limits and
    checks) on plain values: [(t_ns, total)] of the answered states; ``refused`` (a dict) counts
    the refusals by reason (the session's counters)."""
    s = Session(Config(acceleration_cutoff_hz=cutoff_hz))
    s.set_model(model)
    out = []
    for t, m in msgs:
        s.drives("joint_states")
        o = s.joint_state(t, m.name, m.position, m.velocity, t)
        if o.__class__ is Sample:
            s.commit(o)
            out.append((o.t_ns, o.total))
    if refused is not None:
        refused.update({k: v for k, v in s.stats.rejected.items() if v})
    return out


def accuracy(model, layout, quantum=0.0, cutoff_hz=0.0) -> dict:
    msgs, (t, q, qd, qdd) = layout_messages(model, layout, quantum)
    refused = {}
    got = session(model, msgs, cutoff_hz, refused)
    row = {t_: k for k, t_ in enumerate(t.tolist())}
    k = np.array([row[g[0]] for g in got])
    exact = split_torques(model, q[k], qd[k], qdd[k]).total
    total = np.array([g[1] for g in got])
    err = np.linalg.norm(total - exact, axis=1) / np.linalg.norm(exact, axis=1)
    keep = k >= SKIP
    return {"answered_pct": 100.0 * int(keep.sum()) / (N - SKIP),
            "answers_per_state": len(got) / N, "distinct_stamps": len(set(k.tolist())) == len(k),
            "median_err_pct": 100.0 * float(np.median(err[keep])),
            "p95_err_pct": 100.0 * float(np.percentile(err[keep], 95)), "refused": refused}


def full_messages(model, count, rng, layouts=None):
    """Full messages with an extra joint, names shuffled: each message its own order (``layouts``
    None: every one a cache miss) or one of ``layouts`` orders (a stream's fixed layout)."""
    names = list(model.joint_names) + ["gripper_finger_joint"]
    orders = None if layouts is None else [rng.permutation(len(names)) for _ in range(layouts)]
    out = []
    for k in range(count):
        order = rng.permutation(len(names)) if orders is None else orders[k % len(orders)]
        out.append(view([names[i] for i in order], rng.normal(size=len(names)), rng.normal(size=len(names))))
    return out


def bit_for_bit(model, msgs) -> int:
    asm, matcher = JointStateAssembler(model.joint_names), JointMatcher(model.joint_names)
    bad = 0
    for k, m in enumerate(msgs):
        s = asm.add(T0 + k * PERIOD, m.name, m.position, m.velocity)
        q, qd = joint_state_lists(m, matcher)
        bad += not (s.q == q and s.qd == qd and s.velocity_given)
    return bad


def cost(model, msgs, rounds: int) -> dict:
    """Seconds per message, alternating rounds, medians."""
    names = list(model.joint_names)
    h = model.n // 2
    matcher = JointMatcher(names)
    ordered = [joint_state_lists(m, matcher) for m in msgs]            # model order
    parts = [view(names[:h], q[:h], qd[:h]) for q, qd in ordered]
    parts2 = [view(names[h:], q[h:], qd[h:]) for q, qd in ordered]
    today, ours, split = [], [], []
    for _ in range(rounds):
        matcher = JointMatcher(names)
        t0 = time.perf_counter()
        for m in msgs:
            joint_state_lists(m, matcher)
        today.append((time.perf_counter() - t0) / len(msgs))
        asm = JointStateAssembler(names)
        add = asm.add
        t0 = time.perf_counter()
        for k, m in enumerate(msgs):
            add(k, m.name, m.position, m.velocity)
        ours.append((time.perf_counter() - t0) / len(msgs))
        asm = JointStateAssembler(names)
        add = asm.add
        t0 = time.perf_counter()
        for k in range(len(msgs)):
            a, b = parts[k], parts2[k]
            add(k, a.name, a.position, a.velocity)
            add(k, b.name, b.position, b.velocity)
        split.append((time.perf_counter() - t0) / len(msgs))
    ratios = [o / t for o, t in zip(ours, today)]
    return {"today_us": 1e6 * statistics.median(today), "assembler_full_us": 1e6 * statistics.median(ours),
            "ratio_full_vs_today": statistics.median(ratios), "ratios": ratios,
            "assembler_two_parts_us": 1e6 * statistics.median(split)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=15, help="alternating rounds of the cost figures")
    ap.add_argument("--out", help="write the figures as JSON here")
    a = ap.parse_args(argv)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        models = {"puma560": load_model("puma560"), "ur5": load_model(robot_text("ur_description/urdf/ur5_robot.urdf"),
                                                                      tip="tool0")}
    result = {"load_average": os.getloadavg(), "rate_hz": 200, "states": N, "models": {}}
    layouts = ["one message, velocities", "positions only", "two parts, one stamp", "two parts 2 ms apart",
               "three publishers"]
    for name, model in models.items():
        res = result["models"][name] = {}
        for layout in layouts:
            res[layout] = accuracy(model, layout)
        for bits in (17, 20):
            for fc in (0.0, 20.0, 40.0):
                res[f"quantised {bits} bit, cut-off {fc:g} Hz"] = accuracy(model, "quantised", 2 * np.pi / 2**bits, fc)
        rng = np.random.default_rng(28)
        res["full path mismatches"] = bit_for_bit(model, full_messages(model, 2000, rng))
        res["full path cost"] = cost(model, full_messages(model, 2000, rng, layouts=1), a.rounds)
        print(f"{name}:")
        for k, v in res.items():
            if isinstance(v, dict):
                shown = {kk: (round(vv, 4) if isinstance(vv, float) else vv) for kk, vv in v.items() if kk != "ratios"}
                print(f"  {k:38s} {shown}")
            else:
                print(f"  {k:38s} {v}")
    print(f"load average {result['load_average']}")
    if a.out:
        Path(a.out).write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
