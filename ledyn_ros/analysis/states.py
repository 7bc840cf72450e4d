"""The split computed from recorded ``sensor_msgs/JointState`` messages, whatever recorded them.

A bag that ``ros2 bag record /joint_states`` left on a robot holds positions, usually velocities,
sometimes efforts, and no split. ``StatesAnalysis`` takes those messages in file order (one
stream per topic, joints matched to the model by name), estimates q̈ non-causally
(``acceleration``), computes the split with the model and the payload in effect, and accumulates,
with fixed memory:

- the report's error of neglecting the Coriolis/centripetal part, binned by speed and load
  (``bag_tables.BinnedErrors``, the same tables as for a bag of the node);
- where ``effort`` is recorded, measured minus computed total per joint (``EffortErrors``):
  count, mean, RMS, p95 and max of the difference, by speed bin and over the whole run — the
  model's error on this robot.

Messages are taken by the node's own rules (``ledyn_ros.pipeline``): joints in several messages
are assembled into one state as the node assembles them (``pipeline.assembly``: parts within
``max_skew`` seconds, the node's ``joint_states_max_skew``; a state given up is ``stale_joint``);
a message without velocities is positions only (q̇ estimated here, as for a stream without any;
velocities that start or stop end a stretch). Duplicated names, arrays of another length, NaN/inf, a stamp not after the
last one of its topic (out of order or repeated, no clock resets offline) — each is left out and
counted by the node's reason. A gap longer than
``max_gap`` seconds ends a stretch: the estimate restarts after it.
"""
from __future__ import annotations

import copy
import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from ..bags.stamps import NS_PER_S, stamp_ns
from ..dynamics import split_torques
from ..dynamics.metric import coriolis_error_pct
from . import acceleration
from .bag_tables import BinnedErrors
from .formatting import cell, heading, text_table
from .mergeable import (HIST_BINS, ExactSums, changes, exact_parts, exact_ratio, hist_index, hist_quantile,
                        merge_sequences, pack_hist, sum_counts, unpack_hist)
from ..pipeline.assembly import DEFAULT_MAX_SKEW_S, JointStateAssembler
from ..pipeline.joints import JointMatcher, pick
from ..pipeline.payload import NO_PAYLOAD, PayloadRules
from ..pipeline.reasons import Reason, Rejected
from ..pipeline.timeline import StampOrder
from ..pipeline.values import payload_values

BLOCK = 4096
NAME_CACHE = 32                # name lists whose joint order is kept (a bag has a few; hostile ones many)


class EffortErrors:
    """Measured minus computed joint force per joint, by speed bin and over all; fixed memory.

    Per bin: count, the exact sums of d and d² (``mergeable.ExactSums``: Python ints of
    value·2**1074; mean and RMS are rounded once, correctly, when a row is made), a
    histogram of |d|, max |d| and the speed range — so ``merge`` is exact and order-independent."""

    def __init__(self, n: int, bin_width: float):
        self.n, self.bin_width = n, float(bin_width)
        self.bins: dict[int, list] = {}      # bin -> [count (n,), sum, sumsq, hist (n, H), max |d|, smin, smax]
        self.total = None

    @staticmethod
    def _new(n):
        return [np.zeros(n, np.int64), ExactSums(n), ExactSums(n), np.zeros((n, HIST_BINS + 2), np.int64),
                np.zeros(n), math.inf, -math.inf]

    def __getstate__(self):              # histograms pickled sparse (mergeable.pack_hist)
        def packed(a):
            return None if a is None else [*a[:3], pack_hist(a[3]), *a[4:]]
        return self.n, self.bin_width, {k: packed(a) for k, a in self.bins.items()}, packed(self.total)

    def __setstate__(self, st):
        def unpacked(a):
            return None if a is None else [*a[:3], unpack_hist(a[3]), *a[4:]]
        self.n, self.bin_width, bins, total = st
        self.bins = {k: unpacked(a) for k, a in bins.items()}
        self.total = unpacked(total)

    def add(self, speed: np.ndarray, diff: np.ndarray) -> None:
        """``diff`` (N, n), NaN where a joint's effort was not recorded."""
        if len(speed) > BLOCK:
            for r0 in range(0, len(speed), BLOCK):
                self.add(speed[r0:r0 + BLOCK], diff[r0:r0 + BLOCK])
            return
        keep = np.isfinite(speed) & np.any(np.isfinite(diff), axis=1)
        speed, diff = speed[keep], diff[keep]
        if not len(speed):
            return
        if self.total is None:
            self.total = self._new(self.n)
        b = np.floor(speed / self.bin_width).astype(np.int64)
        ok = np.isfinite(diff)
        z = np.where(ok, diff, 0.0)
        idx = np.where(ok, hist_index(np.abs(z)), -1)
        uniq, inv = np.unique(b, return_inverse=True)
        inv = inv.reshape(-1)
        sums = self._sums(z, inv, len(uniq))
        for g, key in enumerate(uniq.tolist()):
            m = inv == g
            acc = self.bins.get(key)
            if acc is None:
                acc = self.bins[key] = self._new(self.n)
            self._accumulate(acc, speed[m], ok[m], z[m], idx[m])
            self._add_sums(acc, [p[g] for p in sums], int(m.sum()))
        self._accumulate(self.total, speed, ok, z, idx)
        self._add_sums(self.total, [p.sum(axis=0) for p in sums], len(z))

    def _accumulate(self, a, s, ok, z, idx) -> None:
        a[0] += ok.sum(axis=0)
        for j in range(self.n):
            col = idx[:, j]
            a[3][j] += np.bincount(col[col >= 0], minlength=HIST_BINS + 2)
        np.maximum(a[4], np.abs(z).max(axis=0), out=a[4])
        a[5], a[6] = min(a[5], float(s.min())), max(a[6], float(s.max()))

    @staticmethod
    def _sums(z, group, groups) -> list:
        """The pieces of the exact sums of d and of d² per bin (``z``: d, 0 where not recorded):
        ``exact_parts`` of each, hi and lo (groups, n, classes)."""
        return [*exact_parts(z, group, groups), *exact_parts(z * z, group, groups)]

    @staticmethod
    def _add_sums(a, parts, rows: int) -> None:
        a[1].add_parts(parts[0], parts[1], rows)
        a[2].add_parts(parts[2], parts[3], rows)

    @staticmethod
    def _merged(a, b):
        return [a[0] + b[0], a[1].merged(b[1]), a[2].merged(b[2]), a[3] + b[3], np.maximum(a[4], b[4]),
                min(a[5], b[5]), max(a[6], b[6])]

    def merge(self, other: "EffortErrors") -> "EffortErrors":
        """A new EffortErrors holding both's samples (exact)."""
        if (self.n, self.bin_width) != (other.n, other.bin_width):
            raise ValueError(f"cannot merge effort errors of {self.n} joints / bin {self.bin_width} with "
                             f"{other.n} / {other.bin_width}")
        out = EffortErrors(self.n, self.bin_width)
        for key in sorted(set(self.bins) | set(other.bins)):
            a, b = self.bins.get(key), other.bins.get(key)
            out.bins[key] = self._merged(a, b) if a is not None and b is not None else copy.deepcopy(a or b)
        if self.total is not None and other.total is not None:
            out.total = self._merged(self.total, other.total)
        else:
            out.total = copy.deepcopy(self.total if self.total is not None else other.total)
        return out

    def _row(self, a, lo, hi) -> dict:
        row = {"speed_lo": lo, "speed_hi": hi, "speed_min": a[5], "speed_max": a[6]}
        sums, squares = a[1].values(), a[2].values()
        for j in range(self.n):
            c = int(a[0][j])
            row[f"count{j + 1}"] = c
            row[f"mean{j + 1}"] = exact_ratio(sums[j], c) if c else None
            row[f"rms{j + 1}"] = math.sqrt(exact_ratio(squares[j], c)) if c else None
            row[f"p95_{j + 1}"] = hist_quantile(a[3][j], c, float(a[4][j]), 0.95) if c else None
            row[f"max{j + 1}"] = float(a[4][j]) if c else None
        return row

    def rows(self) -> list[dict]:
        """One row per speed bin, then the whole run (speed_lo/hi None)."""
        out = [self._row(a, k * self.bin_width, (k + 1) * self.bin_width) for k, a in sorted(self.bins.items())]
        if self.total is not None:
            out.append(self._row(self.total, None, None))
        return out

    @property
    def samples(self) -> int:
        return int(self.total[0].max()) if self.total is not None else 0


class _Stream:
    """The accepted states of one topic not yet estimated (a few windows at most)."""

    FIELDS = ("t", "q", "qd", "effort", "payload", "owned")

    def __init__(self, assembler):
        for name in self.FIELDS:
            setattr(self, name, [])
        self.assembler = assembler            # the node's joint_states assembly (pipeline.assembly)
        self.order = StampOrder(0, 0)         # the node's order check, without clock resets
        self.velocity: bool | None = None     # decided by the first accepted message

    @property
    def last(self) -> int | None:
        return self.order.last

    def clear(self) -> None:
        for name in self.FIELDS:
            setattr(self, name, [])

    def keep_last(self, k: int) -> None:
        for name in self.FIELDS:
            lst = getattr(self, name)
            setattr(self, name, lst[len(lst) - k:] if k else [])


@dataclass
class StatesResult:
    """What a ``StatesAnalysis`` found, small and picklable; ``merge`` is exact and
    order-independent (see ``bag_tables.RunResult``)."""
    order: tuple
    n: int
    how: str                       # the q̈ method text of the summary (without the velocity part)
    payload_model: str
    max_gap_ns: int
    velocity_estimated: bool
    binned: BinnedErrors
    effort: EffortErrors
    rejected: dict                 # reason -> count
    topics: tuple                  # ((order, i), topic) in order of first appearance
    per_topic_counts: dict         # topic -> accepted
    payloads: tuple                # ((order, i), mass) of each payload change
    accepted: int
    samples: int
    gaps: int
    edge: int

    @property
    def per_topic(self) -> dict:
        seen: dict = {}
        for _, t in self.topics:
            seen.setdefault(t, self.per_topic_counts[t])
        return seen

    @property
    def payloads_seen(self) -> list[float]:
        return changes(self.payloads)

    def merge(self, other: "StatesResult") -> "StatesResult":
        for nm in ("n", "how", "payload_model", "max_gap_ns"):
            if getattr(self, nm) != getattr(other, nm):
                raise ValueError(f"cannot merge states results of different {nm}")
        return StatesResult(
            order=min(self.order, other.order), n=self.n, how=self.how, payload_model=self.payload_model,
            max_gap_ns=self.max_gap_ns, velocity_estimated=self.velocity_estimated or other.velocity_estimated,
            binned=self.binned.merge(other.binned), effort=self.effort.merge(other.effort),
            rejected=sum_counts(self.rejected, other.rejected),
            topics=merge_sequences(self.topics, other.topics),
            per_topic_counts=sum_counts(self.per_topic_counts, other.per_topic_counts),
            payloads=merge_sequences(self.payloads, other.payloads),
            accepted=self.accepted + other.accepted, samples=self.samples + other.samples,
            gaps=self.gaps + other.gaps, edge=self.edge + other.edge)

    def summary(self) -> str:
        how = self.how + (" of q̇" if not self.velocity_estimated else ", q̇ and q̈ from q (no velocity recorded)")
        s = (f"{self.samples} samples from {', '.join(f'{t} ({c})' for t, c in self.per_topic.items()) or 'no topic'}"
             f"; {how}; payload model {self.payload_model}")
        if self.edge:
            s += f"; {self.edge} at the ends of stretches without a centred window"
        if self.gaps:
            s += f"; {self.gaps} gap(s) longer than {self.max_gap_ns / NS_PER_S:g} s"
        if self.rejected:
            s += "; left out: " + ", ".join(f"{k} {v}" for k, v in sorted(self.rejected.items()))
        return s


class StatesAnalysis:
    """Feed JointState messages (``feed_state``) and payloads (``feed_payload``) in file order,
    then ``finish()`` and ``result()``; see the module doc.

    ``owned=False`` feeds context (the warm-up before a task's range, the tail after it): it
    updates the streams (q̈ windows, last stamps, gaps, the payload in effect) but nothing of its
    own is counted (rejections included) or accumulated; a sample is owned when its JointState
    message is. ``rows(source="states", stamps, q, qd, qdd, inertial, coriolis, gravity, total,
    err, loads)`` is called once per computed block with the owned samples.
    The context a part needs: before its range, at least W//2 + 1 accepted states per topic (the
    q̈ window's half and the last stamp, for gaps) and the payload in effect; after it, W//2 states
    per topic. Whether a topic has velocities is decided by the first message a part sees.

    A recorded payload is taken in its ``header.frame_id`` as the node takes it: a frame fixed to
    the last moving link (``pipeline.payload.payload_frames``; the empty frame_id is the last link's
    frame); one in another frame, or one the model refuses, is counted by the node's reason and
    the previous payload stays in effect."""

    def __init__(self, model, payload_model: str = "rigid_body", payload=None, method: str = "central",
                 window: int | None = None, max_gap: float = 0.5, bin_width: float = 0.25,
                 order: tuple = (0, 0), rows=None, max_skew: float = DEFAULT_MAX_SKEW_S):
        self.model = model
        self.max_skew_s = float(max_skew)   # the node's joint_states_max_skew (parts of one state)
        self.rows = rows            # per-sample hook (the Parquet table): called once per block
        self.n = model.n
        self.names = list(model.joint_names)
        self.payload_model = payload_model
        self.method = method
        self.window = acceleration.window_of(method, window)
        self._before = acceleration.lookbehind(method, window)
        self._after = acceleration.lookahead(method, window)
        if not max_gap > 0:
            raise ValueError("max_gap must be > 0")
        self.max_gap_ns = int(max_gap * NS_PER_S)
        self.order = tuple(order)
        self.payload_rules = PayloadRules(model, payload_model, empty_frame=True)
        self.frames = self.payload_rules.frames
        self.fixed_payload = payload is not None
        self.payload = (*tuple(payload)[:3], "") if payload is not None else NO_PAYLOAD
        self.payloads_seen: list[float] = [self.payload[0]] if self.fixed_payload else []
        self._last_mass: float | None = None
        self.binned = BinnedErrors(self.n, bin_width)
        self.effort = EffortErrors(self.n, bin_width)
        self.rejected: Counter = Counter()
        self.per_topic: Counter = Counter()
        self.accepted = 0
        self.samples = 0
        self.gaps = 0
        self.velocity_estimated = False
        self._streams: dict[str, _Stream] = {}
        self._matcher = JointMatcher(self.names)

    # -- input --------------------------------------------------------------------------------
    def feed_payload(self, msg, owned: bool = True) -> None:
        if self.fixed_payload:
            return
        p = payload_values(msg)
        why = self.payload_rules.refusal(p)
        if why:
            self.rejected[why] += owned
            return
        self.payload = p
        if owned and self._last_mass != p[0]:
            self.payloads_seen.append(p[0])
        self._last_mass = p[0]

    def feed_state(self, topic: str, msg, owned: bool = True) -> None:
        bad = self._take_state(topic, msg, owned)
        if bad is not None and owned:
            self.rejected[bad] += 1

    def _take_state(self, topic: str, msg, owned: bool) -> str | None:
        """Takes one JointState into its stream; the rejection reason when it is left out."""
        # the node's assembler (pipeline.assembly): a state from one message or from parts within
        # joint_states_max_skew (stale_joint), an empty velocity meaning positions only
        s = self._streams.get(topic)
        if s is None:
            s = self._streams[topic] = _Stream(JointStateAssembler(self.names, (), self.max_skew_s))
        k = len(msg.name)
        vel, eff = msg.velocity, msg.effort
        try:
            if len(eff) not in (0, k):
                raise Rejected(Reason.LENGTH_MISMATCH, "effort not as long as the names")
            state = s.assembler.add(stamp_ns(msg.header.stamp), msg.name, msg.position, vel)
            if state is None:                 # a part waiting for the others
                return None
            t = state.t_ns
            s.order.check(t, False)
        except Rejected as r:
            return r.reason.value
        given = state.velocity_given
        if s.velocity is not None and s.velocity != given:    # velocities start or stop: a new stretch
            self._process(s, final=True)
            s.velocity = None
        if s.velocity is None:
            s.velocity = given
            self.velocity_estimated |= not given
        if s.last is not None and t - s.last > self.max_gap_ns:
            self.gaps += owned
            self._process(s, final=True)
        s.order.accept(t)
        effort = None
        if len(eff) and k:                    # measured effort: of a message with every model joint
            try:
                idx = self._matcher.positions(msg.name)[1]
                effort = np.asarray(eff, dtype=float)[list(idx)]
            except Rejected:
                pass
        s.t.append(t)
        s.q.append(np.array(state.q))
        s.qd.append(np.array(state.qd) if given else None)
        s.effort.append(effort)
        s.payload.append(self.payload)
        s.owned.append(owned)
        if owned:
            self.accepted += 1
            self.per_topic[topic] += 1
        if len(s.t) >= BLOCK + self._before + self._after:
            self._process(s, final=False)
        return None

    def finish(self) -> None:
        for s in self._streams.values():
            self._process(s, final=True)

    @property
    def edge(self) -> int:
        """Accepted states that had no centred window (the ends of each stretch)."""
        return self.accepted - self.samples - sum(sum(s.owned) for s in self._streams.values())

    # -- computing ----------------------------------------------------------------------------
    def model_for(self, payload):
        return self.payload_rules.model_for(payload)

    def _process(self, s: _Stream, final: bool) -> None:
        before, after = self._before, self._after
        N = len(s.t)
        if N >= before + after + 1:
            t = np.array(s.t, dtype=np.int64)
            q = np.array(s.q)
            qd_in = np.array(s.qd) if s.velocity else None
            qd, qdd = acceleration.estimate(t, q, qd_in, self.method, self.window)
            mine = np.flatnonzero(np.array(s.owned[before:N - after], dtype=bool))
            if len(mine):
                rows = mine + before
                self._compute(t[rows], q[rows], qd[mine], qdd[mine], [s.effort[i] for i in rows],
                              [s.payload[i] for i in rows])
        if final:
            s.clear()
        else:
            s.keep_last(before + after)

    def _compute(self, t, q, qd, qdd, efforts, payloads) -> None:
        N = len(q)
        parts = np.full((N, 3, self.n), np.nan)
        for key in set(payloads):
            rows = np.fromiter((p == key for p in payloads), dtype=bool, count=N)
            sp = split_torques(self.model_for(key), q[rows], qd[rows], qdd[rows])
            parts[rows, 0], parts[rows, 1], parts[rows, 2] = sp.inertial, sp.coriolis, sp.gravity
        total = parts.sum(axis=1)
        ok = np.all(np.isfinite(total), axis=1)
        if not ok.all():
            self.rejected["non_finite_result"] += int((~ok).sum())
        loads = np.fromiter((p[0] for p in payloads), dtype=float, count=N)
        speed = np.max(np.abs(qd), axis=1)
        err = coriolis_error_pct(coriolis=parts[:, 1], total=total)
        self.binned.add(loads[ok], speed[ok], err[ok])
        measured = None
        if any(e is not None for e in efforts):
            measured = np.array([e if e is not None else np.full(self.n, np.nan) for e in efforts])
            self.effort.add(speed[ok], (measured - total)[ok])
        if self.rows is not None and ok.any():
            self.rows("states", t[ok], q[ok], qd[ok], qdd[ok], parts[ok, 0], parts[ok, 1], parts[ok, 2],
                      total[ok], err[ok], loads[ok], joints=self.names, arm=self.model.name,
                      effort=None if measured is None else measured[ok])
        self.samples += N

    # -- results ------------------------------------------------------------------------------
    def result(self) -> StatesResult:
        """The counters and accumulators so far (call after ``finish()``), as a StatesResult."""
        o = self.order
        how = f"q̈ {self.method}" + (f" (window {self.window})" if self.method == "savgol" else "")
        return StatesResult(
            order=o, n=self.n, how=how, payload_model=self.payload_model, max_gap_ns=self.max_gap_ns,
            velocity_estimated=self.velocity_estimated, binned=copy.deepcopy(self.binned),
            effort=copy.deepcopy(self.effort), rejected=sum_counts(self.rejected, {}),
            topics=tuple(((o, i), t) for i, t in enumerate(self.per_topic)),
            per_topic_counts=dict(self.per_topic),
            payloads=tuple(((o, i), m) for i, m in enumerate(self.payloads_seen)),
            accepted=self.accepted, samples=self.samples, gaps=self.gaps, edge=self.edge)

    def summary(self) -> str:
        return self.result().summary()


def format_effort(rows, n: int, fmt: str = "text", title: str = "") -> str:
    """Measured minus computed total per joint: RMS / p95 of |diff| / mean, one line per speed bin
    and one for the whole run."""
    header = ["speed rad/s", "samples"] + [f"joint {j} rms/p95/mean" for j in range(1, n + 1)]
    body = []
    for r in rows:
        speed = "all" if r["speed_lo"] is None else f"{r['speed_lo']:.3g}-{r['speed_hi']:.3g}"
        count = max(r[f"count{j}"] for j in range(1, n + 1))
        body.append([speed, str(count)] + [f"{cell(r[f'rms{j}'])}/{cell(r[f'p95_{j}'])}/{cell(r[f'mean{j}'])}"
                                           for j in range(1, n + 1)])
    head = heading(title, fmt)
    return head + text_table(header, body, fmt) + "(N or N·m; measured effort minus the computed total)\n"
