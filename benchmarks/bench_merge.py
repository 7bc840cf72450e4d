#!/usr/bin/env python3
"""What exact, mergeable partial results cost (issue 11): the effort table's exact sums against
the float sums they replaced, and the size and merge time of a part's result.

    .venv/bin/python benchmarks/bench_merge.py [--rounds 5] [--blocks 20]

In one process, alternating rounds, medians:
  effort add   ``states.EffortErrors.add`` on blocks of 4096 samples x 6 joints (the block of
               ``StatesAnalysis``), with its exact sums (Python ints of value·2**1074), against a
               baseline subclass that accumulates plain float64 sums as before the change;
               per sample, and the ratio.
  states       a whole ``StatesAnalysis`` (PUMA 560, central q̈, efforts recorded) fed 20 000
               JointState messages, with the exact effort table against the float baseline one:
               what the exact sums add to the analysis of a robot's bag, per sample.
  result       a ``RunResult`` and a ``StatesResult`` as a 1 kHz hour of one arm gives them
               (3 loads x 12 speed bins, 36 operating points, 12 effort bins): pickled bytes (what a
               Dask worker returns per task) and the time of one ``merge``.
"""
from __future__ import annotations

import argparse
import pickle
import statistics
import time

import numpy as np

from ledyn_ros.analysis import paper
from ledyn_ros.analysis.bag_tables import BinnedErrors, PaperPoints, RunResult
from ledyn_ros.analysis.states import EffortErrors, StatesResult

N, n = 4096, 6


class FloatEffortErrors(EffortErrors):
    """The accumulation before exact sums: float64 sums per block (the baseline)."""

    @staticmethod
    def _new(n):
        a = EffortErrors._new(n)
        a[1], a[2] = np.zeros(n), np.zeros(n)
        return a

    @staticmethod
    def _sums(z, group, groups):
        return [np.stack([np.bincount(group, weights=w[:, j], minlength=groups) for j in range(w.shape[1])], 1)
                for w in (z, z * z)]

    @staticmethod
    def _add_sums(a, parts, rows: int) -> None:
        a[1] += parts[0]
        a[2] += parts[1]


def time_add(cls, blocks) -> float:
    acc = cls(n, 0.25)
    t0 = time.perf_counter()
    for speed, diff in blocks:
        acc.add(speed, diff)
    return (time.perf_counter() - t0) / (len(blocks) * N)


def joint_states(model, N):
    """N JointState-like messages of a sinusoid at 1 kHz with efforts (what StatesAnalysis reads)."""
    from types import SimpleNamespace as NS
    t = np.arange(N) * 1e-3
    w = 2 * np.pi * 0.5 * (1 + 0.1 * np.arange(model.n))
    q, qd = 0.3 + 0.8 * np.sin(w * t[:, None]), 0.8 * w * np.cos(w * t[:, None])
    effort = np.random.default_rng(2).standard_normal((N, model.n))
    names = list(model.joint_names)
    return [NS(header=NS(stamp=NS(sec=1000 + i // 1000, nanosec=(i % 1000) * 1_000_000)), name=names,
               position=q[i], velocity=qd[i], effort=effort[i]) for i in range(N)]


def time_states(model, msgs, effort_cls) -> float:
    from ledyn_ros.analysis.states import StatesAnalysis
    states = StatesAnalysis(model, "paper")
    states.effort = effort_cls(model.n, 0.25)
    t0 = time.perf_counter()
    for m in msgs:
        states.feed_state("/joint_states", m)
    states.finish()
    return (time.perf_counter() - t0) / len(msgs)


def hour_results():
    """A RunResult and a StatesResult with the bins an hour at 1 kHz of one arm fills."""
    rng = np.random.default_rng(1)
    binned, points, effort = BinnedErrors(n, 0.25), PaperPoints(n), EffortErrors(n, 0.25)
    for load in (0.0, 1.0, 2.0):
        speed = rng.uniform(0, 3, 20_000)
        err = 10.0 ** rng.uniform(-3, 2, (20_000, n))
        binned.add(np.full(20_000, load), speed, err)
        points.add(np.full(len(paper.OPERATING_V), load), np.array(paper.OPERATING_V),
                   rng.uniform(0, 30, (len(paper.OPERATING_V), n)))
        effort.add(speed, rng.standard_normal((20_000, n)))
    run = RunResult(order=(0, 0), bin_width=0.25, n=n, meta={"model": ((0, 0), "puma560")},
                    counts=dict.fromkeys(("samples", "incomplete", "unmatched", "matched_by_order",
                                          "rejected_names"), 0),
                    payload_rejected={}, payloads=(), max_recorded_error_diff=0.0,
                    binned=binned, points=points)
    states = StatesResult(order=(0, 0), n=n, how="q̈ central", payload_model="paper", max_gap_ns=500_000_000,
                          velocity_estimated=False, binned=binned, effort=effort, rejected={},
                          topics=(((0, 0), "/joint_states"),), per_topic_counts={"/joint_states": 60_000},
                          payloads=(), accepted=60_000, samples=60_000, gaps=0, edge=2)
    return run, states


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--blocks", type=int, default=20, help="blocks of 4096 samples per round")
    a = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    blocks = []
    for _ in range(a.blocks):
        diff = rng.standard_normal((N, n)) * 10.0 ** rng.uniform(-3, 2, (N, n))
        diff[rng.random((N, n)) < 0.02] = np.nan
        blocks.append((rng.uniform(0, 3, N), diff))
    exact, base = [], []
    for r in range(a.rounds):                    # alternating, each first in every other round
        for cls, out in ((FloatEffortErrors, base), (EffortErrors, exact))[::1 if r % 2 else -1]:
            out.append(time_add(cls, blocks))
    e, b = statistics.median(exact), statistics.median(base)
    print(f"effort add, per sample ({a.rounds} alternating rounds, median): exact sums {e * 1e6:.2f} us, "
          f"float sums {b * 1e6:.2f} us; ratio {e / b:.2f}")
    from ledyn_ros.dynamics import load_model
    model = load_model("puma560")
    msgs = joint_states(model, 20_000)
    time_states(model, msgs[:5000], EffortErrors)                  # compiles the kernels first
    exact, base = [], []
    for r in range(a.rounds):                    # alternating, each first in every other round
        for cls, out in ((FloatEffortErrors, base), (EffortErrors, exact))[::1 if r % 2 else -1]:
            out.append(time_states(model, msgs, cls))
    e, b = statistics.median(exact), statistics.median(base)
    print(f"states analysis, per sample ({a.rounds} alternating rounds, median): with exact sums "
          f"{e * 1e6:.1f} us, with float sums {b * 1e6:.1f} us; ratio {e / b:.2f}")
    run, states = hour_results()
    for name, r in (("RunResult", run), ("StatesResult", states)):
        blob = pickle.dumps(r)
        again = pickle.loads(blob)
        ts = []
        for _ in range(a.rounds):
            t0 = time.perf_counter()
            r.merge(again)
            ts.append(time.perf_counter() - t0)
        print(f"{name}: {len(blob)} bytes pickled; one merge {statistics.median(ts) * 1e3:.1f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
