"""The report's error tables from recorded runs: streaming, memory bounded, no ROS.

A bag of the node holds its inputs and its outputs (``ledyn_ros.bags.topics``), each output
stamped with the stamp of the state it was computed from. ``RunAnalysis`` joins them by
stamp and, per sample, computes the report's error (§4.2)

    Error_i = |(f2_i − f1_i) / f2_i| · 100,   f2 = inertial + coriolis + gravity,  f1 = f2 − coriolis

from the *recorded* parts, and accumulates:

- ``PaperPoints``: samples at the report's operating points (every q_i = 0.4, q̇_i = q̈_i = v for
  v in OPERATING_V; the load in effect from the payload topic, 0 kg when none was sent): the rows
  of Tables 2-4, exact (one value per point; repeated samples must agree, their spread is kept);
- ``BinnedErrors``: every sample, binned by speed s = max_i |q̇_i| (the report's v when all joints
  move alike) and by load: count, median, p95 and max per joint. Memory is fixed: quantiles come
  from a log histogram of 200 bins per decade (1e-6 … 1e6 %), i.e. within ±0.6 % of the exact
  order statistic; max and count are exact;
- ``speed_limits``: per joint and load the largest speed at which the error stays under a
  tolerance (default 5 %): every bin (or operating point) up to it has its statistic below it;
- optionally the split recomputed from the recorded states with another model / payload model
  (``Recompute``), with its own tables and the largest difference to what was recorded.
"""
from __future__ import annotations

import copy
from collections import Counter, OrderedDict
from dataclasses import dataclass, field

import numpy as np

from ..bags.stamps import stamp_ns
from ..bags.topics import NEEDED, OUTPUT_KINDS
from ..dynamics.metric import coriolis_error_pct
from . import paper
from .formatting import cell, heading, text_table
from .mergeable import (HIST_BINS, changes, first_by_order, hist_index, hist_quantile, merge_sequences, pack_hist,
                        same_fields, sum_counts, unpack_hist)
from ..pipeline.estimate import NodeEstimate
from ..pipeline.payload import NO_PAYLOAD, PayloadRules
from ..pipeline.reasons import Rejected
from ..pipeline.session import Config
from ..pipeline.values import header_ns, payload_values

OP_TOL = 1e-9                  # how exactly a state must sit on an operating point
STATE_WINDOW = 4096            # states kept for the join (about 4 s at 1 kHz)
OUTPUT_WINDOW = 64             # samples whose outputs may still be arriving
BLOCK = 4096                   # samples per vectorised block


# ----------------------------------------------------------------------------------------------
# Accumulators
# ----------------------------------------------------------------------------------------------

@dataclass
class _Bin:
    count: int
    hist: np.ndarray          # (n, HIST_BINS + 2): [0] = 0 or below 1e-6 %, [-1] = above 1e6 % or inf
    emax: np.ndarray          # (n,)
    smin: float
    smax: float

    def merged(self, o: "_Bin") -> "_Bin":
        return _Bin(self.count + o.count, self.hist + o.hist, np.maximum(self.emax, o.emax),
                    min(self.smin, o.smin), max(self.smax, o.smax))

    def __getstate__(self):
        return self.count, pack_hist(self.hist), self.emax, self.smin, self.smax

    def __setstate__(self, st):
        self.count, packed, self.emax, self.smin, self.smax = st
        self.hist = unpack_hist(packed)


class BinnedErrors:
    """Error per joint binned by (load, speed); fixed memory per bin. ``merge`` is exact and
    order-independent (counts, histograms, max, min)."""

    def __init__(self, n: int, bin_width: float = 0.25):
        if not bin_width > 0:
            raise ValueError("bin_width must be > 0")
        self.n, self.bin_width = n, float(bin_width)
        self.bins: dict[tuple[float, int], _Bin] = {}
        self.samples = 0

    def merge(self, other: "BinnedErrors") -> "BinnedErrors":
        """A new BinnedErrors holding both's samples."""
        same_fields(self, other, "n", "bin_width")
        out = BinnedErrors(self.n, self.bin_width)
        for key in sorted(set(self.bins) | set(other.bins)):
            a, b = self.bins.get(key), other.bins.get(key)
            out.bins[key] = a.merged(b) if a is not None and b is not None else copy.deepcopy(a or b)
        out.samples = self.samples + other.samples
        return out

    def add(self, loads: np.ndarray, speed: np.ndarray, err: np.ndarray) -> None:
        ok = np.isfinite(speed)
        if not ok.all():
            loads, speed, err = loads[ok], speed[ok], err[ok]
        if len(speed) == 0:
            return
        b = np.floor(speed / self.bin_width).astype(np.int64)
        idx = hist_index(err)                                   # (N, n)
        flat = idx + (np.arange(self.n) * (HIST_BINS + 2))[None, :]
        keys = np.stack([loads, b.astype(float)], axis=1)
        uniq, inv = np.unique(keys, axis=0, return_inverse=True)
        inv = inv.reshape(-1)
        for g, (load, bi) in enumerate(uniq):
            m = inv == g
            key = (float(load), int(bi))
            hist = np.bincount(flat[m].ravel(), minlength=self.n * (HIST_BINS + 2)).reshape(self.n, -1)
            e = err[m]
            s = speed[m]
            cur = self.bins.get(key)
            if cur is None:
                self.bins[key] = _Bin(int(m.sum()), hist, e.max(axis=0), float(s.min()), float(s.max()))
            else:
                cur.count += int(m.sum())
                cur.hist += hist
                np.maximum(cur.emax, e.max(axis=0), out=cur.emax)
                cur.smin, cur.smax = min(cur.smin, float(s.min())), max(cur.smax, float(s.max()))
        self.samples += len(speed)

    def rows(self) -> list[dict]:
        """One row per (load, speed bin): count, speed range, median/p95/max per joint."""
        out = []
        for (load, bi), b in sorted(self.bins.items()):
            row = {"load_kg": load, "speed_lo": bi * self.bin_width, "speed_hi": (bi + 1) * self.bin_width,
                   "speed_min": b.smin, "speed_max": b.smax, "count": b.count}
            for j in range(self.n):
                row[f"median{j + 1}"] = hist_quantile(b.hist[j], b.count, float(b.emax[j]), 0.5)
                row[f"p95_{j + 1}"] = hist_quantile(b.hist[j], b.count, float(b.emax[j]), 0.95)
                row[f"max{j + 1}"] = float(b.emax[j])
            out.append(row)
        return out

    def loads(self) -> list[float]:
        return sorted({k[0] for k in self.bins})


class PaperPoints:
    """The error at each operating point (load, v), exact; repeated samples must agree.

    Per point: the error of its first sample (the first one fed; across merged parts the one of
    the part with the smallest ``order``), the count, and the per-joint min and max over all its
    samples. ``spread`` (in rows) is max over joints of (max − min) of the finite errors — the
    range of the repeated samples, which does not depend on which one came first (before the
    fleet merge it was the largest deviation from the first sample, at most this range)."""

    def __init__(self, n: int, order: tuple = (0, 0)):
        self.n = n
        self.order = tuple(order)
        self.points: dict[tuple[float, float], list] = {}    # -> [err (n,), count, emin, emax, order]
        self.samples = 0

    def add(self, loads, v, err) -> None:
        for load, vv, e in zip(loads, v, err):
            key = (float(load), float(vv))
            cur = self.points.get(key)
            if cur is None:
                self.points[key] = [e.copy(), 1, e.copy(), e.copy(), self.order]
            else:
                cur[1] += 1
                np.fmin(cur[2], e, out=cur[2])
                np.fmax(cur[3], e, out=cur[3])
        self.samples += len(v)

    def merge(self, other: "PaperPoints") -> "PaperPoints":
        """A new PaperPoints holding both's samples; each point's value is the one of the smaller
        order (on equal orders the smaller error bytes, so the merge order never matters)."""
        same_fields(self, other, "n")
        out = PaperPoints(self.n, min(self.order, other.order))
        for key in sorted(set(self.points) | set(other.points)):
            a, b = self.points.get(key), other.points.get(key)
            if a is None or b is None:
                out.points[key] = copy.deepcopy(a or b)
                continue
            first = min(a, b, key=lambda p: (p[4], p[0].tobytes()))
            out.points[key] = [first[0].copy(), a[1] + b[1], np.fmin(a[2], b[2]), np.fmax(a[3], b[3]), first[4]]
        out.samples = self.samples + other.samples
        return out

    def rows(self, arm: str) -> list[dict]:
        """Rows as ``paper.published_rows()``: table, load_kg, arm, v, E1..En (+ count, spread)."""
        table_of = {load: t for t, load in paper.LOADS_BY_TABLE.items()}
        out = []
        for (load, v), (e, count, emin, emax, _) in sorted(self.points.items()):
            table = next((t for l, t in table_of.items() if abs(l - load) <= 1e-9), None)
            with np.errstate(invalid="ignore"):
                d = emax - emin
            d = d[np.isfinite(d)]
            spread = float(d.max()) if d.size else 0.0
            row = {"table": table, "load_kg": load, "arm": arm, "v": v, "count": count, "spread": spread}
            row.update({f"E{i + 1}": float(e[i]) for i in range(self.n)})
            out.append(row)
        return out


def operating_mask(q, qd, qdd):
    """(mask, v): samples at an operating point q_i = 0.4, q̇_i = q̈_i = v ∈ OPERATING_V (q̈ only
    checked where known)."""
    v = qd[:, 0]
    ok = np.all(np.abs(q - paper.Q_OP) <= OP_TOL, axis=1)
    ok &= np.all(np.abs(qd - v[:, None]) <= OP_TOL, axis=1)
    known = np.all(np.isfinite(qdd), axis=1)
    ok &= ~known | np.all(np.abs(qdd - v[:, None]) <= OP_TOL, axis=1)
    ops = np.asarray(paper.OPERATING_V, dtype=float)
    near = np.abs(v[:, None] - ops[None, :]) <= OP_TOL
    ok &= near.any(axis=1)
    vv = np.where(near.any(axis=1), ops[np.argmax(near, axis=1)], v)
    return ok, vv


def speed_limits(binned_rows, n: int, tolerance: float = 5.0, stat: str = "p95") -> list[dict]:
    """Per load and joint: the largest speed with the error below ``tolerance`` (%) in every bin up
    to it (``stat`` = median, p95 or max of the bin). ``limit`` None: already above at the lowest
    bin; ``all_below`` True: never above in the run (the limit is then only a lower bound)."""
    key = {"median": "median{}", "p95": "p95_{}", "max": "max{}"}[stat]
    out = []
    for load in sorted({r["load_kg"] for r in binned_rows}):
        rows = sorted((r for r in binned_rows if r["load_kg"] == load), key=lambda r: r["speed_lo"])
        for j in range(1, n + 1):
            limit, first_bad = None, None
            for r in rows:
                if r[key.format(j)] < tolerance:
                    limit = r["speed_max"]
                else:
                    first_bad = r["speed_min"]
                    break
            out.append({"load_kg": load, "joint": j, "limit": limit, "first_above": first_bad,
                        "all_below": first_bad is None, "tolerance": tolerance, "stat": stat})
    return out


def paper_limits(rows, n: int, tolerance: float = 5.0) -> list[dict]:
    """Per arm, load and joint: the largest operating speed v with E < tolerance at every v' ≤ v."""
    out = []
    for arm in sorted({r["arm"] for r in rows}):
        for load in sorted({r["load_kg"] for r in rows if r["arm"] == arm}):
            rr = sorted((r for r in rows if r["arm"] == arm and r["load_kg"] == load), key=lambda r: r["v"])
            for j in range(1, n + 1):
                limit, first_bad = None, None
                for r in rr:
                    if r[f"E{j}"] < tolerance:
                        limit = r["v"]
                    else:
                        first_bad = r["v"]
                        break
                out.append({"arm": arm, "load_kg": load, "joint": j, "limit": limit,
                            "first_above": first_bad, "all_below": first_bad is None,
                            "tolerance": tolerance})
    return out


# ----------------------------------------------------------------------------------------------
# The split recomputed from the recorded states
# ----------------------------------------------------------------------------------------------

class Recompute:
    """split_torques(model with the recorded payload, q, q̇, q̈) for every sample with a full state.

    q̈ is the recorded one for ``reference``; for ``joint_states`` the node's own estimate
    (``pipeline.acceleration``, with the options of the bag's metadata: RunAnalysis); states the
    node answered without one (the first, after a gap or a clock reset) are left out. A recorded
    payload is taken in its ``header.frame_id`` by the node's rules (``pipeline.payload``; an empty
    frame_id, which the node refuses, is read as the last link's frame for recordings of other tools).
    """

    def __init__(self, model_name: str, payload_model: str = "paper", method: str = "ne", model=None):
        from ..dynamics import load_model
        self.base = model if model is not None else load_model(model_name)
        self.model_name, self.payload_model, self.method = model_name, payload_model, method
        self.rules = PayloadRules(self.base, payload_model, empty_frame=True)
        self.frames = self.rules.frames
        self.samples = 0
        self.skipped = 0
        self.max_diff = {k: np.zeros(self.base.n) for k in ("inertial", "coriolis", "gravity")}

    def model_for(self, payload):
        """The model carrying ``payload`` (mass, com, inertia 9[, frame]); raises Rejected for one
        the model refuses (``refusal`` says why first)."""
        return self.rules.model_for(payload)

    def refusal(self, payload) -> str | None:
        """Why the node would refuse ``payload`` for this model (a reason name), or None."""
        return self.rules.refusal(payload)

    def result(self) -> "RecomputeResult":
        return RecomputeResult(self.model_name, self.payload_model, self.method, self.samples, self.skipped,
                               {k: v.copy() for k, v in self.max_diff.items()})

    def run(self, payload_keys, q, qd, qdd, recorded: dict) -> tuple[np.ndarray, np.ndarray]:
        """(mask of recomputed rows, parts (N, 3, n) with NaN where not recomputed)."""
        from ..dynamics import split_torques
        N, n = q.shape
        full = np.all(np.isfinite(q), 1) & np.all(np.isfinite(qd), 1) & np.all(np.isfinite(qdd), 1)
        parts = np.full((N, 3, n), np.nan)
        for key in set(payload_keys[i] for i in np.flatnonzero(full)):
            rows = np.array([full[i] and payload_keys[i] == key for i in range(N)])
            s = split_torques(self.model_for(key), q[rows], qd[rows], qdd[rows], method=self.method)
            parts[rows, 0], parts[rows, 1], parts[rows, 2] = s.inertial, s.coriolis, s.gravity
        for k, name in enumerate(("inertial", "coriolis", "gravity")):
            d = np.abs(parts[full, k] - recorded[name][full])
            if d.size:
                np.maximum(self.max_diff[name], d.max(axis=0), out=self.max_diff[name])
        self.samples += int(full.sum())
        self.skipped += int((~full).sum())
        return full, parts


@dataclass
class RecomputeResult:
    """The counters of a ``Recompute`` (picklable, no model); ``merge`` is exact."""
    model_name: str
    payload_model: str
    method: str
    samples: int
    skipped: int
    max_diff: dict

    def merge(self, other: "RecomputeResult") -> "RecomputeResult":
        same_fields(self, other, "model_name", "payload_model", "method")
        return RecomputeResult(self.model_name, self.payload_model, self.method, self.samples + other.samples,
                               self.skipped + other.skipped,
                               {k: np.maximum(v, other.max_diff[k]) for k, v in self.max_diff.items()})


# ----------------------------------------------------------------------------------------------
# One run
# ----------------------------------------------------------------------------------------------

@dataclass
class Pending:
    payload: tuple
    owned: bool = True
    parts: dict = field(default_factory=dict)


_RUN_COUNTS = ("samples", "incomplete", "unmatched", "matched_by_order", "rejected_names")
_RUN_META = ("model", "state_source", "payload_model", "joint_names", "sink_error")


@dataclass
class RunResult:
    """What a ``RunAnalysis`` found, small and picklable (accumulators and counters; no messages,
    no models). ``merge`` is exact and order-independent: the results of the owned ranges of a bag,
    merged in any order, equal the result of one unsplit run."""
    order: tuple
    bin_width: float
    n: int | None
    meta: dict                     # name -> (order, value or None): the first by order
    counts: dict                   # _RUN_COUNTS -> int
    payload_rejected: dict         # reason -> count
    payloads: tuple                # ((order, i), mass) of each payload change, by key
    max_recorded_error_diff: float
    binned: BinnedErrors | None = None
    points: PaperPoints | None = None
    binned_re: BinnedErrors | None = None
    points_re: PaperPoints | None = None
    recompute: RecomputeResult | None = None

    def _meta(self, name):
        p = self.meta.get(name)
        return None if p is None else p[1]

    model = property(lambda self: self._meta("model") or "")
    state_source = property(lambda self: self._meta("state_source") or "")
    payload_model = property(lambda self: self._meta("payload_model") or "")
    joint_names = property(lambda self: list(self._meta("joint_names") or []) or None)
    sink_error = property(lambda self: self._meta("sink_error"))
    samples = property(lambda self: self.counts["samples"])
    incomplete = property(lambda self: self.counts["incomplete"])
    unmatched = property(lambda self: self.counts["unmatched"])
    matched_by_order = property(lambda self: self.counts["matched_by_order"])
    rejected_names = property(lambda self: self.counts["rejected_names"])

    @property
    def payloads_seen(self) -> list[float]:
        return changes(self.payloads)

    @property
    def arm(self) -> str:
        return self.model or "unknown"

    def paper_rows(self, recomputed: bool = False) -> list[dict]:
        pts = self.points_re if recomputed else self.points
        return pts.rows(self.arm if not recomputed else f"{self.recompute.model_name}") if pts else []

    def is_paper_run(self) -> bool:
        return bool(self.points and self.points.samples and self.points.samples == self.samples)

    def merge(self, other: "RunResult") -> "RunResult":
        same_fields(self, other, "bin_width")
        if self.n is not None and other.n is not None:
            same_fields(self, other, "n")

        def both(a, b):
            return a.merge(b) if a is not None and b is not None else copy.deepcopy(a if a is not None else b)
        return RunResult(
            order=min(self.order, other.order), bin_width=self.bin_width,
            n=self.n if self.n is not None else other.n,
            meta={k: first_by_order(self.meta.get(k), other.meta.get(k)) for k in _RUN_META},
            counts={k: self.counts[k] + other.counts[k] for k in _RUN_COUNTS},
            payload_rejected=sum_counts(self.payload_rejected, other.payload_rejected),
            payloads=merge_sequences(self.payloads, other.payloads),
            max_recorded_error_diff=max(self.max_recorded_error_diff, other.max_recorded_error_diff),
            binned=both(self.binned, other.binned), points=both(self.points, other.points),
            binned_re=both(self.binned_re, other.binned_re), points_re=both(self.points_re, other.points_re),
            recompute=both(self.recompute, other.recompute))


class BlockTables:
    """The tables of a run's finished samples, one vectorised block at a time (``add``): the §4.2
    error from the recorded parts into ``BinnedErrors`` and ``PaperPoints``, the largest difference
    to the recorded ``coriolis_error``, the split recomputed (``Recompute``) into tables of its own,
    the per-block ``rows`` hook and the Rerun ``sink`` (or a factory of one, made once the joint
    names are known; a sink that fails is dropped, its error kept in ``sink_error``)."""

    def __init__(self, n: int | None, bin_width: float, order: tuple, recompute: Recompute | None = None,
                 sink=None, rows=None):
        self.n = n
        self.bin_width = bin_width
        self.order = order
        self.recompute = recompute
        self.sink = sink
        self.rows = rows
        self.binned: BinnedErrors | None = None
        self.points: PaperPoints | None = None
        self.binned_re: BinnedErrors | None = None
        self.points_re: PaperPoints | None = None
        self.samples = 0
        self.max_recorded_error_diff = 0.0
        self.sink_error: str | None = None

    def ensure(self, n: int) -> None:
        """Accumulators for ``n`` joints (made with the first finished sample)."""
        if self.binned is None:
            self.n = n
            self.binned, self.points = BinnedErrors(n, self.bin_width), PaperPoints(n, self.order)
            if self.recompute is not None:
                self.binned_re, self.points_re = BinnedErrors(n, self.bin_width), PaperPoints(n, self.order)

    def add(self, buf: list[tuple], joint_names, arm: str) -> None:
        """A block of finished samples, each (stamp, recorded parts, (q, q̇, q̈), payload key)."""
        N = len(buf)
        stamps = np.fromiter((b[0] for b in buf), dtype=np.int64, count=N)
        I = np.stack([b[1]["inertial"] for b in buf])
        C = np.stack([b[1]["coriolis"] for b in buf])
        G = np.stack([b[1]["gravity"] for b in buf])
        q = np.stack([b[2][0] for b in buf])
        qd = np.stack([b[2][1] for b in buf])
        qdd = np.stack([b[2][2] for b in buf])
        pkeys = [b[3] for b in buf]
        loads = np.fromiter((k[0] for k in pkeys), dtype=float, count=N)
        total = I + C + G
        err = coriolis_error_pct(coriolis=C, total=total)
        rec_err = [b[1].get("coriolis_error") for b in buf]
        have = [i for i, e in enumerate(rec_err) if e is not None]
        if have:
            d = np.abs(np.stack([rec_err[i] for i in have]) - err[have])
            d = d[np.isfinite(d)]
            if d.size:
                self.max_recorded_error_diff = max(self.max_recorded_error_diff, float(d.max()))
        speed = np.max(np.abs(qd), axis=1)
        self.binned.add(loads, speed, err)
        op, v = operating_mask(q, qd, qdd)
        if op.any():
            self.points.add(loads[op], v[op], err[op])
        self.samples += N
        joints = list(joint_names or [f"joint{j + 1}" for j in range(I.shape[1])])
        if self.rows is not None:
            self.rows("recorded", stamps, q, qd, qdd, I, C, G, total, err, loads, joints=joints, arm=arm)
        if self.recompute is not None:
            full, parts = self.recompute.run(pkeys, q, qd, qdd, {"inertial": I, "coriolis": C, "gravity": G})
            if full.any():
                tot = parts[full].sum(axis=1)
                err_re = coriolis_error_pct(coriolis=parts[full, 1], total=tot)
                if self.rows is not None:
                    self.rows("recomputed", stamps[full], q[full], qd[full], qdd[full], parts[full, 0],
                              parts[full, 1], parts[full, 2], tot, err_re, loads[full], joints=joints,
                              arm=self.recompute.base.name)
                self.binned_re.add(loads[full], speed[full], err_re)
                opf = op[full]
                if opf.any():
                    self.points_re.add(loads[full][opf], v[full][opf], err_re[opf])
        self._to_sink(joints, stamps, I, C, G, total, err)

    def _to_sink(self, joints, stamps, I, C, G, total, err) -> None:
        if self.sink is not None and not hasattr(self.sink, "log_batch"):
            try:      # a factory: made once the joint names are known
                self.sink = self.sink(joints)
            except Exception as exc:  # noqa: BLE001
                self.sink_error, self.sink = str(exc), None
        if self.sink is not None:
            try:
                from ..dynamics import TorqueSplit
                self.sink.log_batch(stamps, TorqueSplit(I, C, G, total), err)
            except Exception as exc:  # noqa: BLE001
                self.sink_error = str(exc)
                self.sink = None

    def close_sink(self) -> None:
        if self.sink is not None and hasattr(self.sink, "close"):
            try:
                self.sink.close()
            except Exception:  # noqa: BLE001 - the .rrd is optional; the tables must not depend on it
                pass


class RunAnalysis:
    """Feed decoded messages in file order (``feed``), then ``finish()`` and ``result()``; see the
    module doc.

    ``feed(kind, msg, owned=False)`` feeds context (the warm-up before a task's range of the bag,
    the tail after it): it updates the streaming state (states kept for the join, the last state
    for q̈, the payload in effect, samples whose outputs are still arriving) but nothing of its own
    is counted or accumulated. A sample is owned when the first output message of its stamp is.
    ``order`` ((bag index, first owned chunk)) decides which part's value is "first" on a merge.
    ``rows(source, stamps, q, qd, qdd, inertial, coriolis, gravity, total, err, loads)`` is called
    once per processed block with the owned samples (source "recorded", then "recomputed").

    The context a part needs for its result to be the unsplit run's share: before its range, the
    payload message in effect and the input states the owned outputs are stamped with (for
    ``joint_states`` also the state before, for q̈); after it, the outputs of its owned samples
    (the node writes them right after their state: one chunk is plenty). Joint order comes from
    ``metadata["joint_names"]`` (else the first message the part sees: give the metadata). Not
    exact across a split: outputs stamped 0 (matched to the latest state when the sample is
    finished) and an input stamp recorded twice (the later one is kept) depend on where a part ends."""

    def __init__(self, metadata: dict | None = None, bin_width: float = 0.25,
                 recompute: Recompute | None = None, sink=None, order: tuple = (0, 0), rows=None):
        meta = dict(metadata or {})
        self._meta = meta
        self.model = meta.get("model", "")
        self.state_source = meta.get("state_source", "")
        self.payload_model = meta.get("payload_model", "")
        jn = meta.get("joint_names", "")
        self.joint_names: list[str] | None = [s.strip() for s in jn.split(",") if s.strip()] or None
        if self.joint_names is None and recompute is not None:      # the model's (joint_states may come in parts)
            self.joint_names = list(recompute.base.joint_names)
        self.bin_width = bin_width
        self.recompute = recompute
        self.order = tuple(order)
        # the accumulators; rows: the per-sample hook (the Parquet table), called once per block
        self.tables = BlockTables(len(self.joint_names) if self.joint_names else None, bin_width, self.order,
                                  recompute, sink, rows)
        self.states = {"joint_states": OrderedDict(), "reference": OrderedDict()}
        self._estimate: NodeEstimate | None = None   # the node's joint_states rules and q̈
        self._last_output: int | None = None    # the stamp of the last output seen
        self.pending: OrderedDict[int, Pending] = OrderedDict()
        self.payload = NO_PAYLOAD
        self._last_mass: float | None = None   # of the last payload taken, owned or not
        self.payloads_seen: list[float] = []
        self.payload_rejected: Counter = Counter()
        self._index_cache: dict[tuple, np.ndarray | None] = {}
        self._buf: list[tuple] = []
        self.incomplete = 0
        self.unmatched = 0
        self.matched_by_order = 0
        self.rejected_names = 0

    # what the tables hold
    n = property(lambda self: self.tables.n)
    binned = property(lambda self: self.tables.binned)
    points = property(lambda self: self.tables.points)
    binned_re = property(lambda self: self.tables.binned_re)
    points_re = property(lambda self: self.tables.points_re)
    samples = property(lambda self: self.tables.samples)
    max_recorded_error_diff = property(lambda self: self.tables.max_recorded_error_diff)
    sink = property(lambda self: self.tables.sink)
    sink_error = property(lambda self: self.tables.sink_error)
    rows = property(lambda self: self.tables.rows)

    # -- input --------------------------------------------------------------------------------
    def set_metadata(self, meta: dict) -> None:
        if self._estimate is None:
            self._meta = {**meta, **self._meta}
        if meta.get("model") and not self.model:
            self.model = meta["model"]
        if meta.get("state_source") and not self.state_source:
            self.state_source = meta["state_source"]
        if meta.get("payload_model") and not self.payload_model:
            self.payload_model = meta["payload_model"]
        if meta.get("joint_names") and not self.joint_names:
            self.joint_names = [s.strip() for s in meta["joint_names"].split(",") if s.strip()]

    def _order(self, names) -> np.ndarray | None:
        key = tuple(names)
        idx = self._index_cache.get(key, False)
        if idx is False:
            if self.joint_names is None:
                self.joint_names = list(key)
            try:
                idx = self._node_estimate().matcher.index(key)
            except Rejected:
                idx = None
            self._index_cache[key] = idx
        return idx

    def _node_estimate(self) -> NodeEstimate:
        """The node's joint_states rules with the bag's options (metadata; the node's defaults where
        a key is missing)."""
        if self._estimate is None:
            self._estimate = NodeEstimate(self.joint_names, Config.from_metadata(self._meta))
        return self._estimate

    def feed(self, kind: str, msg, owned: bool = True, log_time: int = 0) -> None:
        """``log_time``: the record's log time, the node's receive time (an unstamped joint_states
        message is the state at its receive time, as the node takes it)."""
        if kind in OUTPUT_KINDS:
            self._output(kind, msg, owned)
        elif kind == "joint_states":
            self._joint_state(msg, owned, log_time)
        elif kind == "reference":
            self._reference(msg, owned)
        elif kind == "payload":
            self._payload(msg, owned)

    def _remember(self, source: str, stamp: int, value) -> None:
        d = self.states[source]
        d[stamp] = value
        if len(d) > STATE_WINDOW:
            d.popitem(last=False)

    def _joint_state(self, msg, owned: bool = True, log_time: int = 0) -> None:
        """A state by the node's rules (``pipeline``): its joints, its stamp's order and q̈ by the
        node's estimate. The node moves its estimate and order check only with a state it answered:
        here, one whose outputs follow it in the bag (the node writes them right after it)."""
        if self.joint_names is None and len(msg.name):
            self.joint_names = list(msg.name)
        if self.joint_names is None:
            self.rejected_names += owned
            return
        est = self._node_estimate()
        if est.last is not None and self._last_output == est.last[0]:
            est.answered()
        try:
            got = est.take(header_ns(msg) or log_time, msg.name, msg.position, msg.velocity)
        except Rejected:
            self.rejected_names += owned
            return
        if got is None:                   # a part waiting for the others, or no q̇ yet: no answer
            return
        stamp, q, qd, qdd = got
        qdd = np.array(qdd) if qdd is not None else np.full(len(q), np.nan)
        self._remember("joint_states", stamp, (np.array(q), np.array(qd), qdd))

    def _reference(self, msg, owned: bool = True) -> None:
        if not len(msg.points) or not len(msg.joint_names):
            return
        idx = self._order(msg.joint_names)
        if idx is None:
            self.rejected_names += owned
            return
        p = msg.points[0]
        n = len(msg.joint_names)

        def arr(x):
            a = np.asarray(x, float)
            return a[idx] if len(a) == n else np.full(len(idx), np.nan)
        self._remember("reference", stamp_ns(msg.header.stamp), (arr(p.positions), arr(p.velocities),
                                                           arr(p.accelerations)))

    def _payload(self, msg, owned: bool = True) -> None:
        p = payload_values(msg)
        why = self.recompute.refusal(p) if self.recompute is not None else None
        if why:                  # as the node: counted, the previous payload stays in effect
            self.payload_rejected[why] += owned
            return
        self.payload = p
        if owned and self._last_mass != p[0]:
            self.payloads_seen.append(p[0])
        self._last_mass = p[0]

    def _output(self, kind: str, msg, owned: bool = True) -> None:
        idx = self._order(msg.name) if len(msg.name) else None
        if idx is None:
            self.rejected_names += owned
            return
        stamp = stamp_ns(msg.header.stamp)
        self._last_output = stamp
        p = self.pending.get(stamp)
        if p is None:
            p = self.pending[stamp] = Pending(self.payload, owned)
            if len(self.pending) > OUTPUT_WINDOW:
                self._finalize(*self.pending.popitem(last=False))
        eff = np.asarray(msg.effort, float)
        if len(eff) != len(msg.name):
            return
        p.parts[kind] = eff[idx]

    def _lookup(self, stamp: int):
        order = ("reference", "joint_states") if self.state_source == "reference" else ("joint_states", "reference")
        for src in order:
            s = self.states[src].get(stamp)
            if s is not None:
                return s
        for src in order:   # zero/unstamped inputs: the latest state of the driving source
            if self.states[src] and stamp == 0:
                self.matched_by_order += 1
                return next(reversed(self.states[src].values()))
        return None

    def _finalize(self, stamp: int, p: Pending) -> None:
        if not p.owned:          # context: another part of the bag owns this sample
            return
        if not all(k in p.parts for k in NEEDED):
            self.incomplete += 1
            return
        n = len(p.parts["coriolis"])
        self.tables.ensure(n)
        st = self._lookup(stamp)
        if st is None:
            self.unmatched += 1
            nan = np.full(n, np.nan)
            st = (nan, nan, nan)
        self._buf.append((stamp, p.parts, st, p.payload))
        if len(self._buf) >= BLOCK:
            self._process()

    def finish(self) -> None:
        while self.pending:
            self._finalize(*self.pending.popitem(last=False))
        self._process()
        self.tables.close_sink()

    def _process(self) -> None:
        if self._buf:
            buf, self._buf = self._buf, []
            self.tables.add(buf, self.joint_names, self.arm)

    # -- results ------------------------------------------------------------------------------
    def result(self) -> RunResult:
        """The counters and accumulators so far (call after ``finish()``), as a RunResult."""
        o = self.order
        meta = {"model": self.model or None, "state_source": self.state_source or None,
                "payload_model": self.payload_model or None,
                "joint_names": tuple(self.joint_names) if self.joint_names else None,
                "sink_error": self.sink_error}
        return RunResult(
            order=o, bin_width=self.bin_width, n=self.n,
            meta={k: (o, v) for k, v in meta.items()},
            counts={k: getattr(self, k) for k in _RUN_COUNTS},
            payload_rejected=sum_counts(self.payload_rejected, {}),
            payloads=tuple(((o, i), m) for i, m in enumerate(self.payloads_seen)),
            max_recorded_error_diff=self.max_recorded_error_diff,
            binned=copy.deepcopy(self.binned), points=copy.deepcopy(self.points),
            binned_re=copy.deepcopy(self.binned_re), points_re=copy.deepcopy(self.points_re),
            recompute=self.recompute.result() if self.recompute is not None else None)

    @property
    def arm(self) -> str:
        return self.model or "unknown"

    def paper_rows(self, recomputed: bool = False) -> list[dict]:
        return self.result().paper_rows(recomputed)

    def is_paper_run(self) -> bool:
        return self.result().is_paper_run()


# ----------------------------------------------------------------------------------------------
# Formatting
# ----------------------------------------------------------------------------------------------

def format_binned(rows, n: int, fmt: str = "text", title: str = "") -> str:
    """Median / p95 / max of the error (%) per joint, one line per (load, speed bin)."""
    header = ["load kg", "speed rad/s", "samples"] + [f"E{j} med/p95/max" for j in range(1, n + 1)]
    body = []
    for r in rows:
        body.append([f"{r['load_kg']:g}", f"{r['speed_lo']:.3g}-{r['speed_hi']:.3g}", str(r["count"])]
                    + [f"{cell(r[f'median{j}'])}/{cell(r[f'p95_{j}'])}/{cell(r[f'max{j}'])}" for j in range(1, n + 1)])
    head = heading(title, fmt)
    return head + text_table(header, body, fmt)


def format_limits(limits, fmt: str = "text", title: str = "") -> str:
    """The largest speed under the tolerance, one line per (arm/load), one column per joint."""
    groups: OrderedDict = OrderedDict()
    for r in limits:
        groups.setdefault((r.get("arm", ""), r["load_kg"]), []).append(r)
    n = max((r["joint"] for r in limits), default=0)
    header = (["arm"] if any(k[0] for k in groups) else []) + ["load kg"] + [f"joint {j}" for j in range(1, n + 1)]
    body = []
    for (arm, load), rs in groups.items():
        cells = []
        for r in sorted(rs, key=lambda r: r["joint"]):
            if r["limit"] is None:
                cells.append(f"< {cell(r['first_above'])}")
            elif r["all_below"]:
                cells.append(f">= {cell(r['limit'])}")
            else:
                cells.append(cell(r["limit"]))
        body.append(([arm] if any(k[0] for k in groups) else []) + [f"{load:g}"] + cells)
    head = heading(title, fmt)
    note = ("(rad/s; '< v': already above at the lowest speed v; '>= v': never above in the run)\n")
    return head + text_table(header, body, fmt) + ("\n" if fmt == "markdown" else "") + note


def paper_table(rows, fmt: str = "text") -> str:
    """Tables 2-4 beside the published values (the report's layout), via ``paper``; rows of arms
    the report does not have are listed plainly."""
    known = [r for r in rows if r["arm"] in paper.ARMS and r.get("table") is not None]
    other = [r for r in rows if r not in known]
    out = paper.format_comparison(known, fmt=fmt) if known else ""
    if other:
        n = max(int(k[1:]) for k in other[0] if k.startswith("E") and k[1:].isdigit())
        header = ["arm", "load kg", "v"] + [f"E{j}" for j in range(1, n + 1)]
        body = [[r["arm"], f"{r['load_kg']:g}", f"{r['v']:g}"] + [cell(r[f"E{j}"]) for j in range(1, n + 1)]
                for r in other]
        out += ("\n" if out else "") + "Operating points of the report (no published values for these):\n"
        out += text_table(header, body, fmt)
    return out
