"""Partial results merge exactly (issue 11, contract 2 of doc/fleet.md's division of work).

For random data and random split points, and random merge orders, the merged partials equal the
unsplit result bit for bit, and the tables the CLI prints from them byte for byte: each
accumulator on its own, and whole analyses fed real message streams (bags of the project's
recorder, and rosbags-written JointState bags) with ``owned=False`` context around every piece,
as a fleet task feeds its warm-up and tail. The exact float sums are checked against
``fractions.Fraction`` and ``math.fsum``; results survive pickling.
"""
from __future__ import annotations

import contextlib
import io
import math
import pickle
import tempfile
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest

import robot_bags as rb
from ledyn_ros.analysis import cli, fleet, mergeable, paper
from ledyn_ros.analysis.bag_tables import BinnedErrors, PaperPoints, Recompute, RunAnalysis, format_binned
from ledyn_ros.analysis.mergeable import exact_ratio, exact_sums
from ledyn_ros.analysis.states import EffortErrors, StatesAnalysis, format_effort
from ledyn_ros.bags.reader import ReadReport
from ledyn_ros.bags.sources import open_bag
from ledyn_ros.bags.topics import PAYLOAD
from ledyn_ros.dynamics import load_model, split_torques
from ledyn_ros.ros.recording import BagRecorder
from synthetic_run import record_split_run

PUMA = load_model("puma560")
SEEDS = range(6)


# ----------------------------------------------------------------------------------------------
# helpers
# ----------------------------------------------------------------------------------------------

def cuts(rng, N, k):
    """k pieces [a, b) covering 0..N, at random points (some pieces may be empty)."""
    pts = np.sort(rng.integers(0, N + 1, k - 1)) if k > 1 else np.array([], int)
    edges = [0, *pts.tolist(), N]
    return list(zip(edges[:-1], edges[1:]))


def merge_all(rng, parts):
    """Merge ``parts`` in a random order along a random tree."""
    items = list(parts)
    rng.shuffle(items)
    while len(items) > 1:
        i = int(rng.integers(0, len(items) - 1))
        a, b = items[i], items[i + 1]
        items[i:i + 2] = [a.merge(b) if rng.random() < 0.5 else b.merge(a)]
    return items[0]


def same_arrays(a, b) -> bool:
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def assert_same_binned(a: BinnedErrors, b: BinnedErrors):
    assert a.samples == b.samples and sorted(a.bins) == sorted(b.bins)
    for k in a.bins:
        x, y = a.bins[k], b.bins[k]
        assert x.count == y.count and x.smin == y.smin and x.smax == y.smax
        assert same_arrays(x.hist, y.hist) and same_arrays(x.emax, y.emax)
    assert a.rows() == b.rows()
    assert format_binned(a.rows(), a.n) == format_binned(b.rows(), b.n)


def random_errors(rng, N, n):
    """Errors over many decades with zeros, infs and exact repeats (as a bag can have)."""
    e = 10.0 ** rng.uniform(-7, 7, (N, n))
    e[rng.random((N, n)) < 0.02] = 0.0
    e[rng.random((N, n)) < 0.01] = np.inf
    return e


# ----------------------------------------------------------------------------------------------
# the exact sum
# ----------------------------------------------------------------------------------------------

def test_exact_sums_equal_fraction_sums_and_round_correctly():
    rng = np.random.default_rng(1)
    tiny = 5e-324
    for trial in range(20):
        N = int(rng.integers(1, 3000))
        x = rng.standard_normal((N, 3)) * 10.0 ** rng.integers(-300, 300, (N, 3))
        x[rng.random((N, 3)) < 0.05] = 0.0
        x[: min(N, 4), 0] = [tiny, -3 * tiny, 2.5e-310, 1e308][: min(N, 4)]   # subnormals, near max
        if trial == 0:
            x[:, 1] = 1e300                   # a sum far beyond float range stays exact
        sums = exact_sums(x)
        for j in range(3):
            want = sum(Fraction(float(v)) for v in x[:, j])
            assert Fraction(sums[j], 2 ** 1074) == want
            if abs(want) < Fraction(2) ** 1023:
                assert exact_ratio(sums[j], 1) == math.fsum(x[:, j])      # correctly rounded
            c = int(rng.integers(1, 10 ** 6))
            if abs(want / c) < Fraction(2) ** 1023:
                assert exact_ratio(sums[j], c) == float(want / c)


def test_exact_running_sums_do_not_overflow_over_many_blocks():
    """Full 53-bit mantissas at the top of an exponent class, over more rows than one int64 pass
    holds (2**19): the running sum folds into Python ints in time and stays exact."""
    v = math.ldexp((1 << 53) - 1, -53 + 46)        # frexp exponent 46: 46 + 1073 = 1119, 15 mod 16
    assert (np.frexp(v)[1] + 1073) % 16 == 15
    acc = mergeable.ExactSums(2)
    block = np.tile([v, -v], (4096, 1))
    hi, lo = mergeable.exact_parts(block)
    for _ in range(1000):                          # 4 096 000 rows: 2**64 in one int64 without folding
        acc.add_parts(hi[0], lo[0], len(block))
    got = acc.values()
    assert Fraction(got[0], 2 ** 1074) == 4_096_000 * Fraction(v) and got[1] == -got[0]
    with pytest.raises(ValueError, match="at most"):
        mergeable.exact_parts(np.zeros((2 ** 19 + 1, 1)))


def test_exact_sums_of_a_split_are_the_sum_of_the_whole():
    rng = np.random.default_rng(2)
    x = rng.standard_normal((5000, 6)) * 10.0 ** rng.integers(-20, 20, (5000, 6))
    whole = exact_sums(x)
    for _ in range(5):
        parts = [exact_sums(x[a:b]) for a, b in cuts(rng, len(x), 7)]
        assert [sum(p[j] for p in parts) for j in range(6)] == whole


# ----------------------------------------------------------------------------------------------
# accumulators
# ----------------------------------------------------------------------------------------------

@pytest.mark.parametrize("seed", SEEDS)
def test_binned_errors_merge_exactly_in_any_order(seed):
    rng = np.random.default_rng(seed)
    N, n = 4000, 6
    loads = rng.choice([0.0, 1.0, 2.5], N)
    speed = rng.uniform(0, 3, N)
    speed[rng.random(N) < 0.01] = np.nan          # left out, as in add()
    err = random_errors(rng, N, n)
    whole = BinnedErrors(n, 0.25)
    whole.add(loads, speed, err)
    parts = []
    for a, b in cuts(rng, N, int(rng.integers(2, 9))):
        p = BinnedErrors(n, 0.25)
        p.add(loads[a:b], speed[a:b], err[a:b])
        parts.append(p)
    assert_same_binned(merge_all(rng, parts), whole)
    assert_same_binned(pickle.loads(pickle.dumps(whole)), whole)


@pytest.mark.parametrize("seed", SEEDS)
def test_paper_points_merge_exactly_first_by_order(seed):
    rng = np.random.default_rng(seed)
    N, n = 600, 6
    loads = rng.choice([0.0, 1.0, 2.0], N)
    v = rng.choice(paper.OPERATING_V, N)
    err = rng.uniform(0, 30, (N, n))               # repeated points that disagree: spread > 0
    err[rng.random((N, n)) < 0.02] = np.nan
    whole = PaperPoints(n)
    whole.add(loads, v, err)
    parts = []
    for a, b in cuts(rng, N, int(rng.integers(2, 9))):
        p = PaperPoints(n, order=(0, a))
        p.add(loads[a:b], v[a:b], err[a:b])
        parts.append(p)
    merged = merge_all(rng, parts)
    assert merged.samples == whole.samples
    got, want = merged.rows("puma560"), whole.rows("puma560")
    assert [{k: repr(x) for k, x in r.items()} for r in got] == [{k: repr(x) for k, x in r.items()} for r in want]
    # the value is the first sample's; the spread the range of the finite values
    for r in want:
        first = next(i for i in range(N) if loads[i] == r["load_kg"] and v[i] == r["v"])
        assert repr([r[f"E{j + 1}"] for j in range(n)]) == repr(err[first].tolist())
    assert any(r["spread"] > 0 for r in want)


@pytest.mark.parametrize("seed", SEEDS)
def test_effort_errors_merge_exactly_in_any_order(seed):
    rng = np.random.default_rng(seed)
    N, n = 5000, 6
    speed = rng.uniform(0, 2, N)
    diff = rng.standard_normal((N, n)) * 10.0 ** rng.uniform(-6, 3, (N, n))
    diff[rng.random((N, n)) < 0.05] = np.nan      # joints without a recorded effort
    whole = EffortErrors(n, 0.25)
    whole.add(speed, diff)
    parts = []
    for a, b in cuts(rng, N, int(rng.integers(2, 9))):
        p = EffortErrors(n, 0.25)
        p.add(speed[a:b], diff[a:b])
        parts.append(p)
    merged = merge_all(rng, parts)
    got, want = merged.rows(), whole.rows()
    assert [{k: repr(x) for k, x in r.items()} for r in got] == [{k: repr(x) for k, x in r.items()} for r in want]
    assert format_effort(got, n) == format_effort(want, n)
    # mean and RMS are the correctly rounded exact values (fractions), not a float sum's
    total = want[-1]
    for j in range(n):
        d = diff[:, j][np.isfinite(diff[:, j])]
        mean = sum(Fraction(float(x)) for x in d) / len(d)
        ms = sum(Fraction(float(x * x)) for x in d) / len(d)
        assert total[f"mean{j + 1}"] == float(mean)
        assert total[f"rms{j + 1}"] == math.sqrt(float(ms))
    assert pickle.loads(pickle.dumps(whole)).rows() == want


def _report(rng, chunks, order):
    """A ReadReport of a range of synthetic chunks (messages per topic, stamps, damage)."""
    r = ReadReport("bag.mcap", size_bytes=10_000, order=order)
    for c in chunks:
        r.chunks += 1
        r.bytes_read += c["bytes"]
        if c["bad"]:
            r.bad_chunks += 1
            r.skipped.append(c["bad"])
            continue
        for topic, k in c["topics"].items():
            r.messages += k
            r.per_topic[topic] = r.per_topic.get(topic, 0) + k
        r.first_ns = c["t0"] if r.first_ns is None else min(r.first_ns, c["t0"])
        r.last_ns = c["t1"] if r.last_ns is None else max(r.last_ns, c["t1"])
    return r


@pytest.mark.parametrize("seed", SEEDS)
def test_read_reports_merge_exactly_in_any_order(seed):
    rng = np.random.default_rng(seed)
    chunks = []
    for i in range(40):
        t0 = 1000 * i + int(rng.integers(0, 500))
        chunks.append({"bytes": int(rng.integers(100, 300)), "t0": t0, "t1": t0 + int(rng.integers(0, 900)),
                       "topics": {f"/t{int(k)}": int(rng.integers(1, 50)) for k in rng.integers(0, 4, 2)},
                       "bad": f"chunk {i}: CRC mismatch" if rng.random() < 0.2 else None})
    whole = _report(rng, chunks, (0, 0))
    whole.complete, whole.error = False, "truncated at byte 9000"
    parts = []
    for a, b in cuts(rng, len(chunks), int(rng.integers(2, 9))):
        parts.append(_report(rng, chunks[a:b], (0, a)))
    parts[-1].complete, parts[-1].error = False, "truncated at byte 9000"
    parts[0].error = None
    merged = merge_all(rng, parts)
    for k in ("messages", "bytes_read", "chunks", "bad_chunks", "complete", "error", "skipped",
              "per_topic", "first_ns", "last_ns", "size_bytes"):
        assert getattr(merged, k) == getattr(whole, k), k
    assert merged.summary() == whole.summary()
    assert pickle.loads(pickle.dumps(merged)).summary() == whole.summary()


# ----------------------------------------------------------------------------------------------
# whole analyses over real message streams
# ----------------------------------------------------------------------------------------------

def decoded(bag, states_topics=True):
    """The messages of a bag as analyse_bag routes them: (kind, to_states, topic, msg)."""
    stream = open_bag(bag)
    routes, out = {}, []
    for m in stream.messages():
        r = routes.get(m.topic)
        if r is None:
            r = routes[m.topic] = fleet.route(m.topic, m.type_name, bool(states_topics), None)
        if r[0] is None and not r[1]:
            continue
        out.append((r[0], r[1], m.topic, stream.decode(m)))
    return stream, out


def feed(run, states, items, owned):
    for kind, to_states, topic, msg in items:
        if kind is not None and run is not None:
            run.feed(kind, msg, owned=owned)
        if to_states and states is not None:
            states.feed_payload(msg, owned=owned) if kind == PAYLOAD else states.feed_state(topic, msg, owned=owned)


def pieces(rng, msgs, make, k, warm, tail):
    """Results of each piece [a, b) of ``msgs`` fed with owned=False context: the payload message in
    effect before the warm-up, ``warm`` messages before a, ``tail`` after b."""
    out = []
    for a, b in cuts(rng, len(msgs), k):
        run, states = make((0, a))
        w0 = max(0, a - warm)
        last_payload = [m for m in msgs[:w0] if m[0] == PAYLOAD][-1:]
        feed(run, states, last_payload, False)
        feed(run, states, msgs[w0:a], False)
        feed(run, states, msgs[a:b], True)
        feed(run, states, msgs[b:b + tail], False)
        if run is not None:
            run.finish()
        if states is not None:
            states.finish()
        out.append((run.result() if run is not None else None, states.result() if states is not None else None))
    return out


def printed(args, report, run, states, fmt: str = "text") -> tuple:
    """What the CLI prints for one bag in ``fmt`` and writes with --out (every file's bytes; no
    figures), with its paper rows, from results."""
    with tempfile.TemporaryDirectory() as d:
        o = cli.Output(fmt, Path(d), False)
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(io.StringIO()):
            cli.bag_sections(args, o, "bag", report, run, states)
        files = {p.name: p.read_bytes() for p in sorted(Path(d).iterdir())}
    return buf.getvalue(), o.md, o.csv_parts, files, o.paper, o.paper_re


def cli_args(*argv):
    ap = cli.build_parser()
    return ap.parse_args(["bag", *argv])


def assert_same_results(args, report, merged_run, whole_run, merged_states=None, whole_states=None):
    for fmt in ("text", "markdown", "csv"):
        a, b = printed(args, report, merged_run, merged_states, fmt), printed(args, report, whole_run, whole_states, fmt)
        assert a[0] == b[0] and a[1] == b[1] and a[2] == b[2] and a[3] == b[3]
        assert repr(a[4:]) == repr(b[4:])
        assert a[3] and (a[0] or a[2])                # something was printed and written
    if whole_run is not None and whole_run.binned is not None:
        assert_same_binned(merged_run.binned, whole_run.binned)
        assert merged_run.counts == whole_run.counts
        assert merged_run.payloads_seen == whole_run.payloads_seen
    if whole_run is not None and whole_run.recompute is not None:
        for k, v in whole_run.recompute.max_diff.items():
            assert same_arrays(merged_run.recompute.max_diff[k], v)
    if whole_states is not None:
        assert merged_states.summary() == whole_states.summary()
        assert_same_binned(merged_states.binned, whole_states.binned)
        assert repr(merged_states.effort.rows()) == repr(whole_states.effort.rows())


def random_node_bag(tmp_path, rng, source, n=1500):
    """A run as the node records it (driven by ``source``), the load changing twice; driven by
    ``reference``, some samples at operating points whose recorded outputs disagree (so "first"
    and "spread" matter); by ``joint_states``, q̈ is the backward difference across pieces."""
    rec = BagRecorder(str(tmp_path / "bags"), prefix=f"random_{source}", chunk_size=8192)
    rec.add_metadata("ledyn_ros", {"model": "puma560", "payload_model": "paper",
                                   "state_source": source, "joint_names": ",".join(PUMA.joint_names)})
    q = rng.uniform(-1.5, 1.5, (n, 6))
    qd = rng.uniform(-2.0, 2.0, (n, 6)) * rng.uniform(0, 1, (n, 1))
    op = rng.random(n) < 0.2                       # some samples at an operating point
    v = rng.choice(paper.OPERATING_V, n)
    q[op] = paper.Q_OP
    qd[op] = v[op, None]
    qdd = rng.uniform(-2.0, 2.0, (n, 6))
    qdd[op] = v[op, None]
    loads = np.select([np.arange(n) < n // 3, np.arange(n) < 2 * n // 3], [0.0, 1.0], 2.0)
    s = split_torques(PUMA, q, qd, qdd)
    s = type(s)(s.inertial * rng.uniform(0.9, 1.1, (n, 1)), s.coriolis, s.gravity, s.total)
    stamps = 5_000_000_000 + np.arange(n) * 1_000_000
    record_split_run(rec, PUMA.joint_names, stamps, q, qd, qdd, s, loads=loads, state_source=source,
                     state_order=[3, 0, 5, 1, 4, 2])
    assert rec.close()
    return rec.path


@pytest.fixture(scope="module")
def node_bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("merge")
    return {src: random_node_bag(d, np.random.default_rng(11), src) for src in ("reference", "joint_states")}


@pytest.fixture(scope="module")
def node_bag(node_bags):
    return node_bags["joint_states"]


@pytest.mark.parametrize("source,seed", [(src, seed) for src in ("reference", "joint_states") for seed in SEEDS])
def test_a_node_bag_split_anywhere_gives_the_unsplit_tables(node_bags, source, seed):
    rng = np.random.default_rng(100 + seed)
    stream, msgs = decoded(node_bags[source], states_topics=False)
    meta = stream.metadata["ledyn_ros"]
    args = cli_args("--model", "puma560")

    def make(order):
        return RunAnalysis(meta, recompute=Recompute("puma560", "paper", model=PUMA), order=order), None
    whole, _ = make((0, 0))
    feed(whole, None, msgs, True)
    whole.finish()
    whole = whole.result()
    assert whole.samples == 1500 and whole.payloads_seen == [0.0, 1.0, 2.0]
    reference = source == "reference"
    assert whole.recompute.samples == (1500 if reference else 1499)
    assert (whole.points.samples > 100) == reference
    parts = pieces(rng, msgs, make, int(rng.integers(2, 12)), warm=40, tail=40)
    merged = merge_all(rng, [p[0] for p in parts])
    assert_same_results(args, stream.report, merged, whole)
    # pickled, as a worker returns it
    again = merge_all(rng, [pickle.loads(pickle.dumps(p[0])) for p in parts])
    assert printed(args, stream.report, again, None)[0] == printed(args, stream.report, whole, None)[0]
    # the paper rows keep the first sample of each point, and the spread is seen
    rows = merged.paper_rows()
    assert not reference or (any(r["spread"] > 0 for r in rows) and any(r["count"] > 1 for r in rows))


def test_context_alone_counts_nothing(node_bag):
    _, msgs = decoded(node_bag, states_topics=False)
    run = RunAnalysis(recompute=Recompute("puma560", "paper", model=PUMA))
    feed(run, None, msgs, False)
    run.finish()
    r = run.result()
    assert r.samples == 0 and r.binned is None and r.payloads_seen == [] and r.recompute.samples == 0
    assert all(v == 0 for v in r.counts.values())
    # and the same messages owned do count (the check above could fail)
    run = RunAnalysis(recompute=Recompute("puma560", "paper", model=PUMA))
    feed(run, None, msgs, True)
    run.finish()
    assert run.result().samples == 1500


def robot_messages(storage, rng, n=2500):
    """A JointState bag as a robot records it: efforts, a payload change, a gap, a repeated stamp,
    a message without joint names (rejected), in ``storage``."""
    t, q, qd, _ = rb.sinusoid(6, n)
    t = t.copy()
    t[n // 2:] += 2_000_000_000                    # a gap longer than --max-gap
    t[700] = t[699]                                # a repeated stamp: rejected
    s = split_torques(PUMA, q, qd, np.zeros_like(q))
    effort = s.total + rng.standard_normal(s.total.shape) * 0.3
    msgs = list(rb.joint_states_messages(storage, PUMA.joint_names, t, q, qd, effort))
    store = rb.ROS1 if storage == "ros1" else rb.ROS2
    bad = rb.joint_state(store, int(t[900]) + 1, [], [], [])     # no names (some joints only: a part now)
    msgs.insert(901, ("/joint_states", "sensor_msgs/msg/JointState", bad, int(t[900]) + 2))
    frame = PUMA.links[-1].name
    for i, kg in ((300, 1.0), (1800, 2.0), (2200, 2.0)):
        msgs.insert(i, ("/payload", "geometry_msgs/msg/InertiaStamped",
                        rb.inertia_stamped(store, t[i], kg, frame, com=(0.0, 0.0, 0.02)), int(t[i])))
    return msgs


@pytest.mark.parametrize("storage", rb.STORAGES)
def test_a_robot_joint_states_bag_split_anywhere_gives_the_unsplit_tables(tmp_path, storage):
    rng = np.random.default_rng(5)
    bag = rb.write_bag(tmp_path / ("robot.bag" if storage == "ros1" else f"robot_{storage}"), storage,
                       robot_messages(storage, rng))
    stream, msgs = decoded(bag)
    args = cli_args("--model", "puma560", "--payload-model", "rigid_body", "--qdd-method", "savgol")

    def make(order):
        return (RunAnalysis(order=order),
                StatesAnalysis(PUMA, "rigid_body", method="savgol", order=order))
    whole_run, whole_states = make((0, 0))
    feed(whole_run, whole_states, msgs, True)
    whole_run.finish()
    whole_states.finish()
    whole_run, whole_states = whole_run.result(), whole_states.result()
    assert whole_states.gaps == 1 and whole_states.rejected == {"missing_joint": 1, "stamp_repeated": 1}
    assert whole_states.payloads_seen == [1.0, 2.0] and whole_states.effort.samples > 2000
    assert whole_states.edge == 4 * 5              # both ends of 2 stretches, 5 each for a window of 11
    for seed in range(4):
        rng = np.random.default_rng(seed)
        parts = pieces(rng, msgs, make, int(rng.integers(2, 10)), warm=30, tail=30)
        merged_run = merge_all(rng, [p[0] for p in parts])
        merged_states = merge_all(rng, [p[1] for p in parts])
        assert_same_results(args, stream.report, merged_run, whole_run, merged_states, whole_states)


def test_the_rows_hook_gets_owned_samples_once(node_bag):
    _, msgs = decoded(node_bag, states_topics=False)
    got = []

    def rows(source, stamps, q, qd, qdd, inertial, coriolis, gravity, total, err, loads, **kw):
        assert len(stamps) == len(q) == len(total) == len(err) == len(loads)
        got.append((source, stamps.copy()))

    rng = np.random.default_rng(3)
    parts = []
    for a, b in cuts(rng, len(msgs), 5):
        run = RunAnalysis(recompute=Recompute("puma560", "paper", model=PUMA), order=(0, a), rows=rows)
        feed(run, None, msgs[max(0, a - 40):a], False)
        feed(run, None, msgs[a:b], True)
        feed(run, None, msgs[b:b + 40], False)
        run.finish()
        parts.append(run.result())
    for source, want in (("recorded", 1500), ("recomputed", 1499)):
        stamps = np.concatenate([s for src, s in got if src == source])
        assert len(stamps) == want and len(np.unique(stamps)) == want
