"""Stream a rosbag2 MCAP bag without ROS: records in file order, damaged parts skipped and counted.

    stream = BagStream("bags/ledyn_20261214_120000_000000")     # a bag folder or an .mcap file
    for m in stream.messages(topics={"/inverse_dynamics/total"}):   # RawMessage, in file order
        msg = stream.decode(m)                                       # rosbags message object
    stream.report        # ReadReport: messages, bytes read of the file, chunks skipped, the error
    stream.metadata      # {"ledyn_ros": {...}, ...}: the MCAP metadata records seen so far

Reads sequentially with ``mcap.stream_reader.StreamReader`` (memory: one chunk at a time), so an
unfinished bag (no summary after a SIGKILL) or a truncated one is read up to its last whole chunk;
a chunk whose CRC or compression is broken is skipped and the reading goes on after it. Messages
are decoded with ``rosbags`` from the schema text stored in the bag (types registered from the
bag itself, so a custom message type needs nothing installed).

A finished bag can also be read by ranges of whole chunks (what ``analysis.fleet`` splits a large
bag into): ``read_summary(f)`` reads the MCAP summary (chunk indexes: byte offsets, message start/end
times, per-channel message counts from the message index offsets; schemas, channels, metadata) and
``ChunkStream(path, summary).messages(f, spans, owned)`` reads those chunks from a seekable file
object, yielding ``(chunk ordinal, owned, RawMessage)``. A damaged chunk is skipped and counted exactly as
the sequential read does (same ordinal, same reason), and only owned chunks count in the report.
A bag without a usable summary (unfinished, truncated, messages outside chunks) gives None: it is
read sequentially.

    with open(path, "rb") as f:
        summary = read_summary(f)                 # BagSummary or None
        stream = ChunkStream(path, summary)
        for ordinal, owned, m in stream.messages(f, summary.chunks[10:20], owned=range(12, 18)):
            ...
"""
from __future__ import annotations

import io
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator, NamedTuple

import numpy as np
import yaml
import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Header, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk, get_chunk_data_stream

# What reading a damaged or hostile MCAP file raises: mcap's own errors (bad magic, CRC, end of file,
# record limits), the struct, value (bad UTF-8 too) and overflow errors of its record parsing and of
# seeks, StopIteration of a record stream that ends early, IndexError/KeyError of records that refer
# to nothing, OSError and MemoryError of the file, and the decompressors' (zstandard.ZstdError; lz4
# raises RuntimeError). A read that meets one of these stops or skips, counted; it never crashes.
DAMAGE = (McapError, struct.error, ValueError, OverflowError, EOFError, StopIteration, IndexError, KeyError,
          OSError, MemoryError, RuntimeError, zstandard.ZstdError)

MCAP_MAGIC = b"\x89MCAP0\r\n"
RECORD_LIMIT = 512 * 2**20     # a record longer than this is damage, not data
CHUNK_LIMIT = 64 * 2**20       # a chunk that declares more uncompressed bytes is refused unread
                               # (writers here use 0.25-1 MB; rosbag2's default is 768 kB)


def chunk_refused(chunk: Chunk) -> str | None:
    """Why ``chunk`` is not decompressed (None: it may be): a declared uncompressed size above
    CHUNK_LIMIT. zstd is then held to the declared size by the decompressor itself, so a 33 kB
    chunk declaring 1 GiB costs nothing; an lz4 frame is bounded only by lz4's own ratio (at most
    ~255 bytes out per byte in)."""
    if chunk.uncompressed_size > CHUNK_LIMIT:
        return (f"declares {chunk.uncompressed_size} bytes uncompressed, more than the {CHUNK_LIMIT} "
                "accepted; not decompressed")
    return None


class BagError(Exception):
    """Not a bag, or nothing readable in it; the message names the file and what was wrong."""


class RawMessage(NamedTuple):
    topic: str
    type_name: str
    log_time: int
    publish_time: int
    data: bytes
    channel_id: int


class RawBatch:
    """Messages of a stretch of a bag in storage order (an MCAP chunk's, or some read one by one)
    as arrays over one buffer: message i is ``data[offset[i]:offset[i] + length[i]]`` on channel
    ``channel_id[i]`` (``topics``: id -> (topic, type name)); ``encoding`` "cdr" (rosbag2) or
    "ros1". What a bulk decoder takes (``bags.joint_states``); ``message(i)`` is the RawMessage."""
    __slots__ = ("data", "channel_id", "log_time", "publish_time", "offset", "length", "topics", "encoding")

    def __init__(self, data, channel_id, log_time, publish_time, offset, length, topics, encoding="cdr"):
        self.data, self.channel_id, self.log_time, self.publish_time = data, channel_id, log_time, publish_time
        self.offset, self.length, self.topics, self.encoding = offset, length, topics, encoding

    @classmethod
    def of_messages(cls, msgs: list, encoding: str = "cdr") -> "RawBatch":
        lens = np.array([len(m.data) for m in msgs], dtype=np.int64)
        offs = np.zeros(len(msgs), dtype=np.int64)
        np.cumsum(lens[:-1], out=offs[1:])
        return cls(b"".join(m.data for m in msgs), np.array([m.channel_id for m in msgs], dtype=np.int64),
                   np.array([m.log_time for m in msgs], dtype=np.uint64),
                   np.array([m.publish_time for m in msgs], dtype=np.uint64), offs, lens,
                   {m.channel_id: (m.topic, m.type_name) for m in msgs}, encoding)

    def __len__(self) -> int:
        return len(self.offset)

    def message(self, i: int) -> RawMessage:
        cid = int(self.channel_id[i])
        topic, type_name = self.topics[cid]
        at = int(self.offset[i])
        return RawMessage(topic, type_name, int(self.log_time[i]), int(self.publish_time[i]),
                          bytes(self.data[at:at + int(self.length[i])]), cid)


def scan_messages(data: bytes):
    """(channel id, log time, publish time, data offset, data length) arrays of the Message records
    of a chunk's uncompressed ``data``, or None unless every record is a whole Message (at least
    its 22 bytes of fields) or a record of an unknown kind, each within ``data`` (then mcap's own
    parse, ``breakup_chunk``, reads the chunk: its schemas and channels, and any oddity, as before).
    Records of one length at one stride (one topic) are read as numpy views."""
    n = len(data)
    if n == 0:
        z = np.zeros(0, dtype=np.int64)
        return z, z.astype(np.uint64), z.astype(np.uint64), z, z
    if n >= 9 and data[0] == Opcode.MESSAGE:
        stride = 9 + int.from_bytes(data[1:9], "little")
        if stride >= 31 and n % stride == 0:
            k = n // stride
            heads = np.lib.stride_tricks.as_strided(np.frombuffer(data, np.uint8), (k, 9), (stride, 1))
            if np.all(heads == heads[0]):
                def field(at, dt):
                    return np.ndarray((k,), dtype=dt, buffer=data, offset=at, strides=(stride,)).copy()
                starts = np.arange(k, dtype=np.int64) * stride
                return (field(9, "<u2").astype(np.int64), field(15, "<u8"), field(23, "<u8"), starts + 31,
                        np.full(k, stride - 31, dtype=np.int64))
    cids, logs, pubs, offs, lens = [], [], [], [], []
    head = struct.Struct("<BQ")
    fields = struct.Struct("<HIQQ")
    pos = 0
    while pos < n:
        if pos + 9 > n:
            return None
        op, length = head.unpack_from(data, pos)
        end = pos + 9 + length
        if end > n:
            return None
        if op == Opcode.MESSAGE:
            if length < 22:
                return None
            cid, _, log, pub = fields.unpack_from(data, pos + 9)
            cids.append(cid)
            logs.append(log)
            pubs.append(pub)
            offs.append(pos + 31)
            lens.append(length - 22)
        elif op in (Opcode.SCHEMA, Opcode.CHANNEL):
            return None
        pos = end
    return (np.array(cids, dtype=np.int64), np.array(logs, dtype=np.uint64), np.array(pubs, dtype=np.uint64),
            np.array(offs, dtype=np.int64), np.array(lens, dtype=np.int64))


@dataclass
class ReadReport:
    path: Path
    size_bytes: int = 0
    bytes_read: int = 0
    messages: int = 0
    chunks: int = 0
    bad_chunks: int = 0
    complete: bool = False            # the footer was reached
    error: str | None = None          # why reading stopped early (truncation, damage)
    skipped: list[str] = field(default_factory=list)   # why chunks were skipped
    per_topic: dict[str, int] = field(default_factory=dict)
    first_ns: int | None = None
    last_ns: int | None = None
    order: tuple = (0, 0)             # (bag index, first owned chunk) of the range this report read
    skipped_keys: list = field(default_factory=list, repr=False)   # merge keys of ``skipped``
    error_key: tuple | None = None    # the order of the range whose ``error`` this is

    def merge(self, other: "ReadReport") -> "ReadReport":
        """The report of both ranges of one bag, exact and order-independent: sums of messages,
        bytes, chunks and per-topic counts, the skipped chunks' reasons in bag order, the span of
        stamps; complete when a range reached the footer; the error of the last range (by
        ``order``) that stopped early."""
        def keyed(r):
            keys = r.skipped_keys if len(r.skipped_keys) == len(r.skipped) else \
                [(r.order, i) for i in range(len(r.skipped))]
            return list(zip(keys, r.skipped))
        skipped = sorted(keyed(self) + keyed(other), key=lambda p: p[0])
        errors = [(r.error_key or r.order, r.error) for r in (self, other) if r.error]
        last_error = max(errors, key=lambda p: (p[0], p[1])) if errors else (None, None)
        stamps = [x for x in (self.first_ns, other.first_ns) if x is not None]
        ends = [x for x in (self.last_ns, other.last_ns) if x is not None]
        topics = {t: self.per_topic.get(t, 0) + other.per_topic.get(t, 0)
                  for t in sorted(set(self.per_topic) | set(other.per_topic))}
        return ReadReport(
            path=min(self.path, other.path, key=str), size_bytes=max(self.size_bytes, other.size_bytes),
            bytes_read=self.bytes_read + other.bytes_read, messages=self.messages + other.messages,
            chunks=self.chunks + other.chunks, bad_chunks=self.bad_chunks + other.bad_chunks,
            complete=self.complete or other.complete, error=last_error[1],
            skipped=[p[1] for p in skipped], per_topic=topics,
            first_ns=min(stamps) if stamps else None, last_ns=max(ends) if ends else None,
            order=min(self.order, other.order), skipped_keys=[p[0] for p in skipped],
            error_key=last_error[0])

    def summary(self) -> str:
        pct = 100.0 * self.bytes_read / self.size_bytes if self.size_bytes else 0.0
        span = ((self.last_ns - self.first_ns) / 1e9) if self.first_ns is not None else 0.0
        s = f"{self.path}: {self.messages} messages over {span:.3f} s"
        if self.complete and not self.bad_chunks:
            return s + " (complete)"
        s += f"; read {self.bytes_read} of {self.size_bytes} bytes ({pct:.1f} %)"
        if self.bad_chunks:
            s += f"; {self.bad_chunks} damaged chunk(s) skipped (first: {self.skipped[0]})" if self.skipped \
                else f"; {self.bad_chunks} damaged chunk(s) skipped"
        if self.error:
            s += f"; stopped: {self.error}"
        return s


def rosbag2_info(folder: Path) -> dict:
    """The ``rosbag2_bagfile_information`` of a bag folder's metadata.yaml; {} when there is none
    or it cannot be read (the folder's files are then looked at instead)."""
    meta = Path(folder) / "metadata.yaml"
    try:
        info = (yaml.safe_load(meta.read_text()) or {}).get("rosbag2_bagfile_information", {})
        return info if isinstance(info, dict) else {}
    except (yaml.YAMLError, OSError, AttributeError):
        return {}


def resolve_mcap(path) -> Path:
    """The .mcap file of a bag folder (via metadata.yaml, else the only/first *.mcap) or a file."""
    p = Path(path)
    if p.is_dir():
        for rel in rosbag2_info(p).get("relative_file_paths") or []:
            if (p / str(rel)).is_file() and str(rel).endswith(".mcap"):
                return p / str(rel)
        files = sorted(p.glob("*.mcap"))
        if not files:
            raise BagError(f"{p}: a folder without an .mcap file is not an MCAP bag")
        return files[0]
    if not p.exists():
        raise BagError(f"{p}: no such file or folder")
    return p


class _Decoding:
    """Decoding of RawMessages from the schemas and channels a stream has seen (shared by the
    sequential and the chunk-range streams)."""

    schemas: dict[int, Schema]
    channels: dict[int, Channel]

    def _init_decoding(self) -> None:
        self._store = None
        self._registered: set[str] = set()
        self._decoders: dict[str, Callable] = {}

    def topics(self) -> dict[str, str]:
        """topic -> type name of the channels seen so far."""
        return {c.topic: (self.schemas[c.schema_id].name if c.schema_id in self.schemas else "")
                for c in self.channels.values()}

    def _count(self, ch: Channel, log_time: int) -> None:
        rep = self.report
        rep.messages += 1
        rep.per_topic[ch.topic] = rep.per_topic.get(ch.topic, 0) + 1
        if rep.first_ns is None or log_time < rep.first_ns:
            rep.first_ns = log_time
        if rep.last_ns is None or log_time > rep.last_ns:
            rep.last_ns = log_time

    def _raw(self, ch: Channel, r: Message) -> RawMessage:
        sc = self.schemas.get(ch.schema_id)
        return RawMessage(ch.topic, sc.name if sc else "", r.log_time, r.publish_time, r.data, r.channel_id)

    def _chunk_batch(self, record: Chunk, wanted, count: bool) -> tuple[RawBatch | None, str | None]:
        """(the chunk's messages on the ``wanted`` topics as a RawBatch, None) or (None, why the
        chunk is skipped), by the rules of ``open_chunk``; its messages on known channels are
        counted in the report if ``count``, as one by one."""
        why = chunk_refused(record)
        if why:
            return None, why
        try:
            stream, size = get_chunk_data_stream(record, validate_crc=True)
            data = stream.read(size)
        except DAMAGE as exc:                     # damaged: skip it, keep going
            return None, f"{type(exc).__name__}: {exc}"
        scan = scan_messages(data)
        if scan is None:                          # schemas, channels or odd records in it: mcap's parse
            inner, why = open_chunk(record)
            if why:
                return None, why
            out = list(self._chunk_messages(inner, wanted, count))
            return RawBatch.of_messages(out), None
        cid, log, pub, off, length = scan
        ids, first = np.unique(cid, return_index=True)
        known = [int(c) for c in ids[np.argsort(first)] if int(c) in self.channels]   # first-seen order
        keep = np.isin(cid, known)
        if count and known:
            rep = self.report
            rep.messages += int(keep.sum())
            for c in known:
                topic = self.channels[c].topic
                rep.per_topic[topic] = rep.per_topic.get(topic, 0) + int(np.count_nonzero(cid == c))
            lo, hi = int(log[keep].min()), int(log[keep].max())
            rep.first_ns = lo if rep.first_ns is None else min(rep.first_ns, lo)
            rep.last_ns = hi if rep.last_ns is None else max(rep.last_ns, hi)
        sel = [c for c in known if wanted is None or self.channels[c].topic in wanted]
        if len(sel) < len(ids):
            keep = np.isin(cid, sel)
            cid, log, pub, off, length = cid[keep], log[keep], pub[keep], off[keep], length[keep]
        topics = {}
        for c in sel:
            ch = self.channels[c]
            sc = self.schemas.get(ch.schema_id)
            topics[c] = (ch.topic, sc.name if sc else "")
        return RawBatch(data, cid, log, pub, off, length, topics), None

    def _chunk_messages(self, inner, wanted, count: bool) -> Iterator[RawMessage]:
        """The messages of a chunk's records on known channels and ``wanted`` topics (counted if
        ``count``); its schemas and channels are taken as they come."""
        for r in inner:
            if isinstance(r, Message):
                ch = self.channels.get(r.channel_id)
                if ch is None:
                    continue
                if count:
                    self._count(ch, r.log_time)
                if wanted is None or ch.topic in wanted:
                    yield self._raw(ch, r)
            elif isinstance(r, Schema):
                self.schemas.setdefault(r.id, r)
            elif isinstance(r, Channel):
                self.channels.setdefault(r.id, r)

    def bulk_decodable(self, m: RawMessage) -> bool:
        """Whether messages of ``m``'s type and channel may be decoded by ``bags.joint_states``
        (the bag defines sensor_msgs/JointState as sensor_msgs does): ``decode`` gives the same."""
        from .joint_states import JOINT_STATE_TYPE, is_standard
        if m.type_name != JOINT_STATE_TYPE:
            return False
        try:
            if m.type_name not in self._decoders:
                self._decoder_for(m)
        except (BagError, KeyError, ValueError):  # no usable schema: left to ``decode`` (which refuses)
            return False
        except Exception:  # noqa: BLE001 - rosbags' own parse errors of a schema have no common base
            return False
        return is_standard(self._store)

    # -- decoding -----------------------------------------------------------------------------
    def decode(self, m: RawMessage):
        """The message as a rosbags object (fields as in ROS; float arrays are numpy arrays)."""
        fn = self._decoders.get(m.type_name)
        if fn is None:
            fn = self._decoder_for(m)
        return fn(m.data)

    def _decoder_for(self, m: RawMessage):
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore
        if self._store is None:
            self._store = get_typestore(Stores.EMPTY)
        ch = self.channels[m.channel_id]
        sc = self.schemas.get(ch.schema_id)
        if sc is None or sc.encoding != "ros2msg":
            raise BagError(f"{m.topic}: no ros2msg schema to decode {m.type_name!r}")
        if m.type_name not in self._registered:
            types = _types_from_concatenated(sc.name, sc.data.decode("utf-8"), get_types_from_msg)
            self._store.register({k: v for k, v in types.items() if k not in self._store.fielddefs})
            self._registered.add(m.type_name)
        store, name = self._store, m.type_name

        def fn(data: bytes):
            return store.deserialize_cdr(data, name)
        self._decoders[m.type_name] = fn
        return fn


def open_chunk(record: Chunk) -> tuple[list | None, str | None]:
    """(the records inside ``record``, None) or (None, why it is skipped): refused unread (too
    large a declared size) or damaged (CRC, compression). The one rule of both reads."""
    why = chunk_refused(record)
    if why:
        return None, why
    try:
        return breakup_chunk(record, validate_crc=True), None
    except DAMAGE as exc:                         # damaged: skip it, keep going
        return None, f"{type(exc).__name__}: {exc}"


class _IndexSkipped:
    """A message index record passed over unparsed (its entries are not needed by a pass)."""
    __slots__ = ()


_INDEX_SKIPPED = _IndexSkipped()


class _Records(StreamReader):
    """mcap's StreamReader, with message index records consumed without building their entries
    (a Python object per message, most of a sequential pass's time otherwise): the same bytes are
    read and the same errors raised where the record is cut short, so a damaged file is read as
    before."""

    def _read_record(self, opcode: int, length: int):
        if opcode != Opcode.MESSAGE_INDEX:
            return super()._read_record(opcode, length)
        stream = self._stream
        stream.read2()
        todo = -(-stream.read4() // MESSAGE_INDEX_ENTRY) * MESSAGE_INDEX_ENTRY   # whole entries, as parsed
        while todo:
            got = len(stream.read(min(todo, 1 << 20)))      # raises EndOfFile when nothing is left
            todo -= got
            if todo and got % 8:                            # an entry's 8-byte field cut short
                raise struct.error("unpack requires a buffer of 8 bytes")
        return _INDEX_SKIPPED


class BagStream(_Decoding):
    """One pass over one bag. ``messages()`` may be called once."""

    def __init__(self, path, progress: Callable[[int], None] | None = None):
        ref = path if hasattr(path, "data_url") else None        # a locations.BagRef: ref.open()
        self.path = ref.data_url if ref is not None else resolve_mcap(path)
        self._open = ref.open if ref is not None else (lambda: open(self.path, "rb", buffering=1 << 20))
        self.report = ReadReport(self.path)
        self.metadata: dict[str, dict[str, str]] = {}
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.profile = ""
        self._progress = progress
        self._init_decoding()
        try:
            self.report.size_bytes = ref.data_size if ref is not None else os.path.getsize(self.path)
            with self._open() as f:
                magic = f.read(8)
        except OSError as exc:
            raise BagError(f"{self.path}: cannot read: {exc.strerror or exc}") from None
        if magic != MCAP_MAGIC:
            raise BagError(f"{self.path}: not an MCAP file (starts with {magic[:8]!r}, expected the "
                           f"MCAP magic {MCAP_MAGIC!r})")

    # -- reading ------------------------------------------------------------------------------
    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        wanted = set(topics) if topics is not None else None
        with self._open() as f:
            for record in self._walk(f):
                if isinstance(record, Chunk):
                    inner, why = open_chunk(record)
                    self._chunk_read(record, why)
                    for r in inner or ():
                        out = self._handle(r, wanted)
                        if out is not None:
                            yield out
                else:
                    out = self._handle(record, wanted)
                    if out is not None:
                        yield out
        if self._progress is not None:
            self._progress(self.report.bytes_read)

    def batches(self, topics: Iterable[str] | None = None) -> Iterator[RawBatch]:
        """The messages of ``messages()`` as RawBatches: a chunk's at once (a message outside
        chunks alone), the report kept as ``messages()`` keeps it."""
        wanted = set(topics) if topics is not None else None
        with self._open() as f:
            for record in self._walk(f):
                if isinstance(record, Chunk):
                    batch, why = self._chunk_batch(record, wanted, count=True)
                    self._chunk_read(record, why)
                    if batch is not None and len(batch):
                        yield batch
                else:
                    out = self._handle(record, wanted)
                    if out is not None:
                        yield RawBatch.of_messages([out])
        if self._progress is not None:
            self._progress(self.report.bytes_read)

    def _walk(self, f) -> Iterator:
        """The records of the open file in order (chunks whole); damage ends the walk (counted)."""
        rep = self.report
        reader = _Records(f, emit_chunks=True, validate_crcs=False, record_size_limit=RECORD_LIMIT)
        records = reader.records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except DAMAGE as exc:                  # any damage ends the read, never a crash
                rep.error = _describe(exc, f.tell())
                break
            yield record
            if isinstance(record, Footer):
                rep.complete = True
            rep.bytes_read = f.tell()
            if self._progress is not None:
                self._progress(rep.bytes_read)
        rep.bytes_read = rep.size_bytes if rep.complete else min(rep.bytes_read or f.tell(), rep.size_bytes)

    def _chunk_read(self, record: Chunk, why: str | None) -> None:
        rep = self.report
        rep.chunks += 1
        if why:
            rep.bad_chunks += 1
            rep.skipped.append(f"chunk {rep.chunks} at {record.message_start_time} ns: {why}")

    def _handle(self, r, wanted) -> RawMessage | None:
        if isinstance(r, Message):
            ch = self.channels.get(r.channel_id)
            if ch is None:
                return None
            self._count(ch, r.log_time)
            if wanted is not None and ch.topic not in wanted:
                return None
            return self._raw(ch, r)
        if isinstance(r, Schema):
            self.schemas.setdefault(r.id, r)
        elif isinstance(r, Channel):
            self.channels.setdefault(r.id, r)
        elif isinstance(r, Metadata):
            self.metadata[r.name] = dict(r.metadata)
        elif r.__class__.__name__ == "Header":
            self.profile = getattr(r, "profile", "")
        return None


# ----------------------------------------------------------------------------------------------
# Chunk ranges of a finished bag
# ----------------------------------------------------------------------------------------------

MESSAGE_INDEX_HEAD = 15       # opcode 1 + record length 8 + channel id 2 + array length 4
MESSAGE_INDEX_ENTRY = 16      # log time 8 + offset 8


@dataclass(frozen=True)
class ChunkSpan:
    """One chunk of a bag, from its chunk index: ``ordinal`` is its number in file order (1 =
    first, as the sequential read counts), ``counts`` the messages per channel id (from the sizes
    of its message index records), None when they cannot be told."""
    ordinal: int
    offset: int
    length: int
    start_ns: int
    end_ns: int
    counts: tuple[tuple[int, int], ...] | None

    def count(self, channel_id: int) -> int:
        return dict(self.counts or ()).get(channel_id, 0)


@dataclass
class BagSummary:
    """What the planner and a chunk-range read need of a finished MCAP file (small, picklable)."""
    size: int
    chunks: list[ChunkSpan]
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    metadata: list[tuple[int, str, dict]]          # (record offset, name, key/values), file order
    profile: str = ""

    def type_of(self, channel_id: int) -> str:
        ch = self.channels.get(channel_id)
        sc = self.schemas.get(ch.schema_id) if ch is not None else None
        return sc.name if sc is not None else ""


def _message_counts(ci) -> tuple[tuple[int, int], ...] | None:
    """Messages per channel of a chunk from its index's message index offsets (each record is
    15 + 16·count bytes, written one after another after the chunk); None when they do not fit."""
    items = sorted(ci.message_index_offsets.items(), key=lambda kv: kv[1])
    if not items:
        return ()
    end = items[0][1] + ci.message_index_length
    out = []
    for k, (cid, off) in enumerate(items):
        nxt = items[k + 1][1] if k + 1 < len(items) else end
        body = nxt - off - MESSAGE_INDEX_HEAD
        if body < 0 or body % MESSAGE_INDEX_ENTRY:
            return None
        out.append((int(cid), body // MESSAGE_INDEX_ENTRY))
    return tuple(sorted(out))


def read_summary(f) -> BagSummary | None:
    """The summary of the MCAP file open (binary, seekable) as ``f``; None when it has no usable
    one: no footer or summary (unfinished, truncated), no chunk index, chunk indexes that do not
    fit the file, or messages the chunk indexes do not account for (statistics against the
    message index sizes). Never raises for a damaged file."""
    from mcap.reader import FOOTER_SIZE, SeekingReader
    try:
        f.seek(0, io.SEEK_END)
        size = f.tell()
        f.seek(0)
        summary = SeekingReader(f, record_size_limit=RECORD_LIMIT).get_summary()
        f.seek(-(FOOTER_SIZE + len(MCAP_MAGIC)), io.SEEK_END)     # the footer: where the summary starts
        footer = next(StreamReader(f, skip_magic=True, record_size_limit=RECORD_LIMIT).records)
    except DAMAGE:                                # no footer / damaged summary: read it sequentially
        return None
    if summary is None or not summary.chunk_indexes or not isinstance(footer, Footer):
        return None
    data_end = footer.summary_start or size
    indexes = sorted(summary.chunk_indexes, key=lambda ci: ci.chunk_start_offset)
    chunks, pos = [], len(MCAP_MAGIC)
    for k, ci in enumerate(indexes):
        if ci.chunk_start_offset < pos or ci.chunk_length > RECORD_LIMIT \
                or ci.chunk_start_offset + ci.chunk_length > data_end:
            return None
        pos = ci.chunk_start_offset + ci.chunk_length
        chunks.append(ChunkSpan(k + 1, ci.chunk_start_offset, ci.chunk_length, ci.message_start_time,
                                ci.message_end_time, _message_counts(ci)))
    stats = summary.statistics
    if stats is None or any(c.counts is None for c in chunks) \
            or sum(n for c in chunks for _, n in c.counts) != stats.message_count:
        return None
    metadata = []
    try:
        for mi in sorted(summary.metadata_indexes, key=lambda m: m.offset):
            f.seek(mi.offset)
            rec = next(StreamReader(f, skip_magic=True, record_size_limit=RECORD_LIMIT).records)
            if isinstance(rec, Metadata):
                metadata.append((mi.offset, rec.name, dict(rec.metadata)))
        f.seek(len(MCAP_MAGIC))
        head = next(StreamReader(f, skip_magic=True, record_size_limit=RECORD_LIMIT).records)
    except DAMAGE:                                # an index that points at no record: not usable
        return None
    profile = head.profile if isinstance(head, Header) else ""
    return BagSummary(size, chunks, dict(summary.schemas), dict(summary.channels), metadata, profile)


class ChunkStream(_Decoding):
    """A read of some whole chunks of a finished bag (``read_summary``), like ``BagStream``:
    ``report`` counts only the owned chunks (messages, per topic, first/last stamps, damaged chunks
    by their file ordinal), so the reports of ranges that cover the bag once add up to the
    sequential read's; ``metadata`` holds the metadata records before the chunk being read, then
    all of them once the read is over (as a sequential read sees them)."""

    def __init__(self, path, summary: BagSummary, progress: Callable[[int], None] | None = None):
        self.path = path                   # as the sequential read names it: a Path, or a URL
        self.summary = summary
        self.report = ReadReport(self.path, size_bytes=summary.size)
        self.metadata: dict[str, dict[str, str]] = {}
        self.schemas = dict(summary.schemas)
        self.channels = dict(summary.channels)
        self.profile = summary.profile
        self._progress = progress
        self._init_decoding()

    def messages(self, f, spans: Iterable[ChunkSpan], owned, topics: Iterable[str] | None = None
                 ) -> Iterator[tuple[int, bool, RawMessage]]:
        """(chunk ordinal, owned, message) of the chunks ``spans`` read from ``f`` in file order;
        ``owned``: the ordinals whose messages and damage count in the report."""
        wanted = set(topics) if topics is not None else None
        for span, own, record, why in self._spans(f, spans, owned):
            inner = None
            if why is None:
                inner, why = open_chunk(record)
            self._chunk_read(span, own, record, why)
            for m in self._chunk_messages(inner or (), wanted, own):
                yield span.ordinal, own, m

    def batches(self, f, spans: Iterable[ChunkSpan], owned, topics: Iterable[str] | None = None
                ) -> Iterator[tuple[int, bool, RawBatch]]:
        """(chunk ordinal, owned, RawBatch) of ``messages()``' chunks, a chunk's messages at once."""
        wanted = set(topics) if topics is not None else None
        for span, own, record, why in self._spans(f, spans, owned):
            batch = None
            if why is None:
                batch, why = self._chunk_batch(record, wanted, count=own)
            self._chunk_read(span, own, record, why)
            if batch is not None and len(batch):
                yield span.ordinal, own, batch

    def _spans(self, f, spans, owned) -> Iterator[tuple]:
        """(span, owned, chunk record or None, why it cannot be read or None) of each span."""
        rep = self.report
        done = 0
        for span in spans:
            self._metadata_before(span.offset)
            own = span.ordinal in owned
            record, why = None, None
            try:
                f.seek(span.offset)
                data = f.read(span.length)
                record = next(StreamReader(io.BytesIO(data), skip_magic=True, emit_chunks=True,
                                           validate_crcs=False, record_size_limit=RECORD_LIMIT).records)
            except DAMAGE as exc:                 # the index points at damage: skip the chunk
                why = f"{type(exc).__name__}: {exc}"
            if why is None and not isinstance(record, Chunk):
                why = f"the chunk index points at a {type(record).__name__} record, not a chunk"
            yield span, own, record, why
            if own:
                done += span.length
                if self._progress is not None:
                    self._progress(done)
        self._metadata_before(self.summary.size)
        rep.complete = True                # the file has its footer and summary
        rep.bytes_read = rep.size_bytes

    def _chunk_read(self, span: ChunkSpan, own: bool, record, why: str | None) -> None:
        if not own:
            return
        rep = self.report
        rep.chunks += 1
        if why:
            rep.bad_chunks += 1
            start = record.message_start_time if isinstance(record, Chunk) else span.start_ns
            rep.skipped.append(f"chunk {span.ordinal} at {start} ns: {why}")

    def _metadata_before(self, offset: int) -> None:
        for off, name, data in self.summary.metadata:
            if off < offset:
                self.metadata[name] = data


def _types_from_concatenated(name: str, text: str, get_types_from_msg) -> dict:
    """Split a rosbag2 concatenated definition (``===`` lines, ``MSG: pkg/Type``) into its types."""
    sep = "=" * 80
    blocks = text.split("\n" + sep + "\n")
    out = dict(get_types_from_msg(blocks[0], name))
    for block in blocks[1:]:
        head, _, body = block.partition("\n")
        head = head.strip()
        if not head.startswith("MSG:"):
            continue
        tn = head[4:].strip()
        parts = tn.split("/")
        if len(parts) == 2:
            tn = f"{parts[0]}/msg/{parts[1]}"
        out.update(get_types_from_msg(body, tn))
    return out


def _describe(exc: Exception, offset: int) -> str:
    kind = type(exc).__name__
    if kind == "error":
        kind = "struct.error"
    text = str(exc) or "unexpected end of file"
    if kind in ("EndOfFile", "EOFError") or "unpack requires" in text:
        text = "the file ends inside a record (truncated; no summary)"
    return f"{kind} near byte {offset}: {text}"
