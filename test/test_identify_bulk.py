"""The bulk path of ``ledyn_identify``'s data (issue 24, speed): JointState CDR decoded many
messages at a time (``bags.joint_states``), MCAP chunks read as arrays (``reader.RawBatch``), the
fit and the sums streamed by blocks (``identify.data``) — against rosbags, message by message, as
the independent check: the same values bit for bit, the same messages refused under the same
reasons, and sums within the rounding bound of the per-term sums they replace."""
from __future__ import annotations

import dataclasses
import struct
from pathlib import Path

import numpy as np
import pytest
from robot_bags import ROS2, joint_state, write_bag

from ledyn_ros.bags import reader as bag_reader
from ledyn_ros.bags import sources
from ledyn_ros.bags.joint_states import JOINT_STATE_TYPE, decode_batch, decode_list
from ledyn_ros.bags.sources import open_bag
from ledyn_ros.identify import data
from ledyn_ros.identify.data import BLOCK, Job, Settings, Sums, accumulate, local_fit
from ledyn_ros.identify.model_io import load_for_identification
from ledyn_ros.identify.regressor import Regressor

T0 = 1_767_225_600 * 10**9


def cdr(msg, little=True) -> bytes:
    return bytes(ROS2.serialize_cdr(msg, JOINT_STATE_TYPE, little_endian=little))


def same_as_rosbags(raw: bytes, group, k) -> None:
    """Message ``k`` of ``group`` is what rosbags makes of ``raw``, to the bit."""
    m = ROS2.deserialize_cdr(raw, JOINT_STATE_TYPE)
    assert group.names == tuple(m.name) and group.frame_id == m.header.frame_id
    assert (group.sec[k], group.nanosec[k]) == (m.header.stamp.sec, m.header.stamp.nanosec)
    for mine, theirs in ((group.position, m.position), (group.velocity, m.velocity), (group.effort, m.effort)):
        assert mine.dtype == np.float64 and mine.shape[1] == len(theirs)
        assert np.array_equal(mine[k].view(np.uint64), np.asarray(theirs, np.float64).view(np.uint64))


def check_batch(datas) -> tuple[list, np.ndarray]:
    """decode_list(datas): every message in a group is rosbags' to the bit; every message rosbags
    refuses is left to the per-message decoder (in ``rest``)."""
    groups, rest = decode_list(datas)
    seen = np.concatenate([g.index for g in groups] + [rest]) if groups or rest.size else np.zeros(0, int)
    assert sorted(seen.tolist()) == list(range(len(datas)))
    for g in groups:
        for k, i in enumerate(g.index.tolist()):
            same_as_rosbags(datas[i], g, k)
    return groups, rest


def variety():
    """Well-formed JointStates of many layouts: both endiannesses, frame ids, empty arrays, names."""
    rng = np.random.default_rng(1)
    out = []
    for little in (True, False):
        for names, frame in ((["a", "bb", "ccc"], ""), (["ccc", "a", "bb", "extra_joint"], "base_link"),
                             (["j%d" % i for i in range(7)], "x"), ([], ""), (["ü_joint", "b"], "wörld")):
            n = len(names)
            for kind in range(4):
                q = rng.normal(size=n)
                q[:1] = np.nan if kind == 3 else q[:1]
                eff = rng.normal(size=n) if kind != 1 else None
                qd = rng.normal(size=n) if kind != 2 else None
                stamp = T0 + int(rng.integers(0, 10**12)) if kind else 0
                out.append(cdr(joint_state(ROS2, stamp, names, q, qd, eff, frame_id=frame), little))
    return out


def test_bulk_decoding_equals_rosbags_on_every_layout():
    datas = variety()
    groups, rest = check_batch(datas)
    assert rest.size == 0                       # nothing well-formed is left to the slow path
    assert {g.names for g in groups} >= {("a", "bb", "ccc"), ("ü_joint", "b"), ()}
    # many messages of one layout at one stride (an MCAP chunk) and gathered (mixed lengths)
    one = [cdr(joint_state(ROS2, T0 + k, ["a", "b"], [k, -k], [0.5, 1.5], [2.0 * k, 1.0]), little=k % 3 != 0)
           for k in range(50)]
    groups, rest = check_batch(one + datas[:5] + one)
    assert rest.size == 0 and sum(len(g.index) for g in groups) == 105


def test_truncated_and_garbled_payloads_never_differ_from_rosbags():
    """Every prefix of a message, and seeded random corruptions of its bytes: what the bulk path
    takes is rosbags' to the bit, what rosbags refuses goes to the per-message decoder."""
    base = variety()
    refused = 0
    cases = []
    for raw in base[:6] + base[20:23]:
        cases += [raw[:k] for k in range(len(raw))]              # every truncation
        cases += [raw + b"\x00" * k for k in (1, 3, 4, 9)]          # trailing bytes (≤ 3 accepted)
    rng = np.random.default_rng(7)
    for _ in range(3000):
        raw = bytearray(base[int(rng.integers(len(base)))])
        for _ in range(int(rng.integers(1, 4))):
            raw[int(rng.integers(len(raw)))] = int(rng.integers(256))
        cases.append(bytes(raw))
    cases.append(b"")
    groups, rest = check_batch(cases)
    for i in rest.tolist():
        try:
            ROS2.deserialize_cdr(cases[i], JOINT_STATE_TYPE)
        except Exception:  # noqa: BLE001 - rosbags' own refusal, whatever its kind
            refused += 1
    assert refused > 1000                       # the corruptions did hit the layout
    # a batch of equal-length rows with one corrupted layout byte: both rows decided separately
    good = cdr(joint_state(ROS2, T0, ["a", "b"], [1.0, 2.0], None, [3.0, 4.0]))
    bad = bytearray(good)
    bad[12] = 0xFF                              # frame_id length
    groups, rest = decode_batch(good + bytes(bad) + good, [0, len(good), 2 * len(good)], [len(good)] * 3)
    assert [g.index.tolist() for g in groups] == [[0, 2]] and rest.tolist() == [1]


# ---- bags: the whole path against the per-message one -----------------------------------------

def puma():
    model, _ = load_for_identification("puma560", None, None)
    return Regressor(model)


@pytest.fixture(scope="module")
def reg():
    return puma()


def bag_messages(reg, n_msgs=7000):
    """(topic, type, raw CDR bytes, log time) of a robot's joint states with everything a bag may
    hold: the joints in another order and extra joints, the name set changing mid-bag, big-endian
    messages, a stretch without effort, a NaN, stamps going back, a zero stamp (the log time is
    used), truncated and garbled payloads, another topic in between."""
    names = reg.model.joint_names
    n = len(names)
    t = np.arange(n_msgs) * 1e-3
    w = 1.0 + 0.2 * np.arange(n)
    q = 0.5 * np.sin(w * t[:, None])
    tau = np.cos(1.3 * w * t[:, None]) + 0.01 * np.random.default_rng(3).normal(size=(n_msgs, n))
    out = []
    for k in range(n_msgs):
        log = T0 + k * 1_000_000
        stamp = log - (5_000_000 if k == 4000 else 0)               # one stamp back in time
        if k < 2500:
            order, extra = list(range(n))[::-1], ["gripper"]
        else:
            order, extra = [2, 0, 1, 5, 3, 4][:n] + list(range(6, n)), ["aux_a", "aux_b"]
        nm = [names[i] for i in order] + extra
        pos = [q[k, i] for i in order] + [0.0] * len(extra)
        eff = [tau[k, i] for i in order] + [0.0] * len(extra)
        if k == 3100:
            pos[1] = np.nan
        msg = joint_state(ROS2, 0 if k == 1200 else stamp, nm, pos, None, None if 1500 <= k < 1510 else eff)
        raw = cdr(msg, little=not (3000 <= k < 3600))
        if k == 2000:
            raw = raw[:37]                                          # truncated
        elif k == 2100:
            raw = bytes([0, 1, 0, 0]) + b"\xff" * (len(raw) - 4)    # garbled
        elif k == 2200:
            raw = b"\x00\x07\x00\x00" + raw[4:]                     # no CDR encapsulation
        out.append(("/joint_states", JOINT_STATE_TYPE, raw, log))
        if k % 97 == 0:
            out.append(("/other", "std_msgs/msg/String", bytes(ROS2.serialize_cdr(
                ROS2.types["std_msgs/msg/String"](data="x" * (k % 7)), "std_msgs/msg/String")), log))
    return out


def write_raw(path: Path, storage: str, messages) -> Path:
    from rosbags.rosbag2 import StoragePlugin, Writer
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    conns = {}
    with Writer(path, version=8, storage_plugin=plugin) as w:
        for topic, typ, raw, log in messages:
            c = conns.get(topic) or conns.setdefault(topic, w.add_connection(topic, typ, typestore=ROS2))
            w.write(c, log, raw)
    return path


def reference(bag: Path, reg, settings: Settings):
    """The per-message path: rosbags' own reader decodes every message; each is checked and
    counted one by one; the kept samples' regressor rows in their blocks."""
    from rosbags.highlevel import AnyReader
    names = reg.model.joint_names
    ref = dict(messages=0, skipped={}, seen=set(), has_effort=False)
    t, X = [], []

    def skip(why):
        ref["skipped"][why] = ref["skipped"].get(why, 0) + 1
    with AnyReader([bag], default_typestore=ROS2) as r:
        for conn, log, raw in r.messages():
            if conn.msgtype != JOINT_STATE_TYPE:
                continue
            try:
                m = r.deserialize(raw, conn.msgtype)
            except Exception:  # noqa: BLE001 - rosbags' refusal
                skip("undecodable")
                continue
            ref["messages"] += 1
            ref["seen"] |= set(m.name)
            ref["has_effort"] |= len(m.effort) > 0
            st = m.header.stamp
            stamp = st.sec * 10**9 + st.nanosec if (st.sec or st.nanosec) else log
            pos = {nm: i for i, nm in enumerate(m.name)}
            if any(nm not in pos for nm in names):
                skip("missing_joints")
            elif len(m.effort) != len(m.name):
                skip("no_effort")
            elif len(m.position) != len(m.name):
                skip("missing_joints")
            else:
                row = [m.position[pos[nm]] for nm in names] + [m.effort[pos[nm]] for nm in names]
                if not np.all(np.isfinite(row)):
                    skip("not_finite")
                elif t and stamp <= max(t):
                    skip("stamp_not_increasing")
                else:
                    t.append(stamp)
                    X.append(row)
    t, X = np.array(t, np.int64), np.array(X)
    slot = t // int(round(1e9 / settings.rate))
    centres = np.flatnonzero(np.concatenate(([True], slot[1:] != slot[:-1])))
    blocks, n = [], reg.model.n
    for lo in range(0, len(centres), BLOCK):
        ok, c0, c1, c2 = local_fit(t, X, centres[lo:lo + BLOCK], settings.window, settings.degree,
                                   int(settings.max_gap * 1e9))
        Y = reg.matrix(c0[ok, :n], c1[ok, :n], c2[ok, :n])
        mask = np.ones((int(ok.sum()), n))
        if "coulomb" in reg.friction:
            mask[np.abs(c1[ok, :n]) < settings.reversal] = 0.0
        blocks.append((Y, c0[ok, n:], mask))
    return ref, blocks


def compare(sums: Sums, ref, blocks, reg) -> None:
    assert sums.messages == ref["messages"] and sums.skipped == dict(sorted(ref["skipped"].items()))
    assert sums.seen_joints == ref["seen"] and sums.has_effort == ref["has_effort"]
    # the same rows in the same blocks: the sums of Sums.add_block over them, to the bit
    again = Sums(reg.model.n, reg.p)
    for Y, tau, mask in blocks:
        again.add_block(Y, tau, mask)
    assert sums.G.values() == again.G.values() and sums.b.values() == again.b.values()
    assert sums.c.values() == again.c.values() and sums.rows == again.rows
    assert sums.samples == sum(len(Y) for Y, _, _ in blocks)
    # against the plain per-term sums (einsum, as before the bulk path): each block's float sum of
    # B terms is within γ_B·Σ|terms| of the exact one, whatever the order, so the two within twice that
    G, b, _, _ = sums.arrays()
    G_ref, b_ref, G_abs, b_abs = 0, 0, 0, 0
    for Y, tau, mask in blocks:
        Ym, tm = Y * mask[:, :, None], tau * mask
        G_ref = G_ref + np.einsum("bjp,bjq->jpq", Ym, Ym)
        b_ref = b_ref + np.einsum("bjp,bj->jp", Ym, tm)
        G_abs = G_abs + np.einsum("bjp,bjq->jpq", np.abs(Ym), np.abs(Ym))
        b_abs = b_abs + np.einsum("bjp,bj->jp", np.abs(Ym), np.abs(tm))
    k = 2 * BLOCK + len(blocks) + 2           # both blocks' sums, the test's sum over blocks, the rounding
    gamma = k * 2.0**-53 / (1 - k * 2.0**-53)
    assert np.all(np.abs(G - G_ref) <= gamma * G_abs + 1e-300)
    assert np.all(np.abs(b - b_ref) <= gamma * b_abs + 1e-300)
    assert np.any(G != 0)


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_identify_sums_equal_the_per_message_path(storage, reg, tmp_path, monkeypatch):
    monkeypatch.setattr(sources, "BATCH", 999)           # SQLite3: several batches, the last one partial
    bag = write_raw(tmp_path / "run", storage, bag_messages(reg))
    settings = Settings(rate=1000.0)                     # every message a kept sample: > one block
    job = Job("puma560", None, None, reg.friction, settings)
    sums = accumulate([bag], reg, job)
    ref, blocks = reference(bag, reg, settings)
    assert len(blocks) >= 3
    assert {"undecodable", "no_effort", "not_finite", "stamp_not_increasing"} <= set(sums.skipped)
    compare(sums, ref, blocks, reg)
    # the bulk path did the work: only the garbled messages went message by message
    decoded = []
    cls = type(open_bag(bag))
    orig = cls.decode
    monkeypatch.setattr(cls, "decode", lambda self, m: decoded.append(m) or orig(self, m))
    assert accumulate([bag], reg, job).G.values() == sums.G.values()
    assert 3 <= len(decoded) <= 10


def test_chunk_ranges_read_as_the_whole_bag(reg, tmp_path):
    """Tasks of chunk ranges (fleet's planner) read by batches: each message decoded once by its
    owner, the sums within the blocks' rounding of the whole read, the counts exact."""
    bag = write_raw(tmp_path / "run", "mcap", bag_messages(reg, 12000))
    job = Job("puma560", None, None, reg.friction, Settings())
    whole = accumulate([bag], reg, job)
    split = accumulate([bag], reg, job, target_bytes=1_000_000)
    assert len(split.sources) >= 3
    for f in ("messages", "skipped", "samples", "rows", "near_reversal", "no_window", "seen_joints"):
        assert getattr(split, f) == getattr(whole, f), f
    Gw, bw, cw, _ = whole.arrays()
    Gs, bs, cs, _ = split.arrays()
    assert np.allclose(Gs, Gw, rtol=1e-12, atol=1e-9) and np.allclose(bs, bw, rtol=1e-12, atol=1e-9)


def test_a_bag_with_its_own_joint_state_definition_is_decoded_message_by_message(tmp_path):
    """A bag may define sensor_msgs/msg/JointState otherwise: then the bulk path is not used."""
    from mcap.writer import Writer
    from ledyn_ros.bags.definitions import message_definition
    text = message_definition(JOINT_STATE_TYPE).replace("float64[] position", "float64[] position\nint32 extra")
    path = tmp_path / "own.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        sid = w.register_schema(JOINT_STATE_TYPE, "ros2msg", text.encode())
        cid = w.register_channel("/joint_states", "cdr", sid)
        w.add_message(cid, T0, cdr(joint_state(ROS2, T0, ["a"], [1.0], None, [2.0])), T0)
        w.finish()
    stream = open_bag(path)
    m = next(iter(stream.messages()))
    assert stream.bulk_decodable(m) is False
    stream2 = open_bag(write_bag(tmp_path / "std", "mcap", [("/joint_states", JOINT_STATE_TYPE,
                                                             joint_state(ROS2, T0, ["a"], [1.0]), T0)]))
    assert stream2.bulk_decodable(next(iter(stream2.messages()))) is True


# ---- the reader's batches against its message-by-message read ---------------------------------

def mcap_bag(path: Path, compression: str = "zstd", chunk_size: int = 20_000) -> Path:
    """An MCAP file written with the mcap library (small zstd chunks, two topics interleaved, the
    schemas and channels outside the chunks): what a recorder other than rosbags leaves."""
    from mcap.writer import CompressionType, Writer
    from ledyn_ros.bags.definitions import message_definition
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=chunk_size, compression=CompressionType[compression.upper()])
        w.start(profile="ros2")
        sid = w.register_schema(JOINT_STATE_TYPE, "ros2msg", message_definition(JOINT_STATE_TYPE).encode())
        a = w.register_channel("/joint_states", "cdr", sid)
        b = w.register_channel("/other_states", "cdr", sid)
        for k in range(3000):
            w.add_message(a, T0 + k * 10**6, cdr(joint_state(ROS2, T0 + k * 10**6, ["a", "b"], [k, 1.0], None,
                                                             [0.5, k])), T0 + k * 10**6)
            if k % 3 == 0:
                w.add_message(b, T0 + k * 10**6, cdr(joint_state(ROS2, T0, ["c"] * (k % 5), [1.0] * (k % 5))),
                              T0 + k * 10**6)
        w.finish()
    return path


def flat(batches):
    out = []
    for b in batches:
        out += [b.message(i) for i in range(len(b))]
    return out


def same_read(path: Path, topics=None) -> None:
    one, two = open_bag(path), open_bag(path)
    a = list(one.messages(topics=topics))
    b = flat(two.batches(topics=topics))
    assert a == b
    assert dataclasses.asdict(one.report) == dataclasses.asdict(two.report)


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_batches_are_the_messages_of_the_sequential_read(tmp_path, compression):
    path = mcap_bag(tmp_path / "a.mcap", compression)
    same_read(path)
    same_read(path, topics={"/joint_states"})
    # a chunk with a broken CRC and the file cut in its middle: skipped and stopped alike
    raw = bytearray(path.read_bytes())
    with open(path, "rb") as f:
        summary = bag_reader.read_summary(f)
    c = summary.chunks[3]
    raw[c.offset + c.length - 5] ^= 0xFF
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(bytes(raw[:summary.chunks[7].offset + 100]))
    same_read(broken)
    damaged = open_bag(broken)
    list(damaged.batches())
    assert damaged.report.bad_chunks == 1 and damaged.report.error


def test_chunk_range_batches_are_its_messages(tmp_path):
    path = mcap_bag(tmp_path / "a.mcap")
    with open(path, "rb") as f:
        summary = bag_reader.read_summary(f)
        spans = summary.chunks[2:9]
        one = bag_reader.ChunkStream(path, summary)
        a = list(one.messages(f, spans, range(4, 8), topics={"/joint_states"}))
        two = bag_reader.ChunkStream(path, summary)
        b = [(o, own, m) for o, own, batch in two.batches(f, spans, range(4, 8), topics={"/joint_states"})
             for m in flat([batch])]
    assert a == b and len(a) > 100
    assert dataclasses.asdict(one.report) == dataclasses.asdict(two.report)


def test_a_file_cut_anywhere_reads_as_with_mcaps_own_record_reader(tmp_path, monkeypatch):
    """Message index records are passed over unparsed (``reader._Records``): a file cut at any
    byte, inside an index too, reads exactly as with mcap's StreamReader that parses them."""
    path = mcap_bag(tmp_path / "a.mcap", "none", chunk_size=4000)
    raw = path.read_bytes()
    with open(path, "rb") as f:
        summary = bag_reader.read_summary(f)
    cuts = set()
    for c in summary.chunks[:4]:
        end = c.offset + c.length            # the chunk's message index records follow it
        cuts |= {end + d for d in (0, 1, 9, 10, 14, 15, 16, 20, 23, 24, 31, 40)}
    cuts |= {len(raw) - d for d in (1, 7, 30)}
    for cut in sorted(cuts):
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(raw[:cut])
        ours = bag_reader.BagStream(p)
        a = list(ours.messages())
        with monkeypatch.context() as m:
            m.setattr(bag_reader, "_Records", bag_reader.StreamReader)
            theirs = bag_reader.BagStream(p)
            b = list(theirs.messages())
        assert a == b, cut
        assert dataclasses.asdict(ours.report) == dataclasses.asdict(theirs.report), cut


def test_scan_of_a_chunk_with_records_of_several_lengths():
    """The record walk of a chunk (several topics, unknown records) gives mcap's messages; a
    chunk with a schema or a record cut short is left to mcap's own parse (None)."""
    def rec(op, body):
        return struct.pack("<BQ", op, len(body)) + body

    def msg(cid, log, payload):
        return rec(5, struct.pack("<HIQQ", cid, 7, log, log + 1) + payload)
    body = msg(1, 10, b"abc") + rec(0x7F, b"??") + msg(2, 11, b"") + msg(1, 12, b"x" * 40)
    cid, log, pub, off, length = bag_reader.scan_messages(body)
    assert cid.tolist() == [1, 2, 1] and log.tolist() == [10, 11, 12] and pub.tolist() == [11, 12, 13]
    assert [body[o:o + n] for o, n in zip(off.tolist(), length.tolist())] == [b"abc", b"", b"x" * 40]
    uniform = b"".join(msg(3, k, b"0123456789") for k in range(5))
    cid, log, pub, off, length = bag_reader.scan_messages(uniform)
    assert cid.tolist() == [3] * 5 and log.tolist() == list(range(5)) and length.tolist() == [10] * 5
    assert bag_reader.scan_messages(body + rec(3, b"schema")) is None
    assert bag_reader.scan_messages(body[:-3]) is None
    assert bag_reader.scan_messages(rec(5, b"short")) is None
    assert data.stamps_ns([0, 2], [0, 5], [7, 9]).tolist() == [7, 2 * 10**9 + 5]


def test_the_streamed_fit_keeps_only_the_rows_its_windows_need(reg):
    """_Fit on a long stream in batches: the rows it holds stay below a block's reach plus a batch
    (memory bounded whatever the length), and the sums are those of one pass over all rows."""
    n, N, batch = reg.model.n, 30_000, 1000
    t = T0 + np.arange(N, dtype=np.int64) * 1_000_000
    q = 0.4 * np.sin(np.outer(np.arange(N) * 1e-3, 1.0 + 0.1 * np.arange(n)))
    tau = np.cos(q)
    settings = Settings(rate=1000.0)
    streamed = Sums(n, reg.p)
    fit = data._Fit(reg, settings, streamed)
    held = 0
    for lo in range(0, N, batch):
        fit.push(t[lo:lo + batch], q[lo:lo + batch], tau[lo:lo + batch], np.ones(min(batch, N - lo), bool))
        held = max(held, len(fit.t))
    fit.finish()
    assert held <= BLOCK + settings.window + batch
    whole = Sums(n, reg.p)
    one = data._Fit(reg, settings, whole)
    one.push(t, q, tau, np.ones(N, bool))
    one.finish()
    assert streamed.G.values() == whole.G.values() and streamed.b.values() == whole.b.values()
    assert streamed.samples == whole.samples == N - settings.window + 1
