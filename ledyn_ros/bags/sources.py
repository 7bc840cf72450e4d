"""Any bag, one interface: rosbag2 MCAP, rosbag2 SQLite3 (``.db3``) and ROS 1 (``.bag``).

    stream = open_bag(path)        # a folder, an .mcap, a .db3 or a .bag file
    for m in stream.messages():    # RawMessage, in the storage's order
        msg = stream.decode(m)     # a rosbags message object
    stream.report                  # ReadReport: messages, bytes, whether the end was reached, why not

MCAP goes through ``reader.BagStream`` (it reads an unfinished or damaged file up to its last
whole chunk). SQLite3 and ROS 1 bags go through rosbags' own readers (``rosbags.highlevel.AnyReader``:
time order, one message at a time from the storage, so memory stays bounded); their message types
come from the definitions stored in the bag, else from rosbags' ROS 2 Jazzy / ROS 1 Noetic types.
A storage that fails part-way ends the read with the reason in ``report.error``; what was read
before stays.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Iterable, Iterator

from .reader import BagError, BagStream, RawBatch, RawMessage, ReadReport
from .storage import storage_of

BATCH = 4096                    # messages per RawBatch of a SQLite3 / ROS 1 bag


def open_bag(path, progress=None):
    """A stream over the bag at ``path`` (see the module doc): a path, or a ``locations.BagRef``
    (remote MCAP is read in place; remote SQLite3 / ROS 1 from a temporary local copy, removed when
    the stream has been read); raises BagError."""
    from .locations import BagRef
    if isinstance(path, BagRef):
        return _open_ref(path, progress)
    storage = storage_of(path)
    if storage == "mcap":
        return BagStream(path, progress=progress)
    return RosbagsStream(path, storage)


def _open_ref(ref, progress=None):
    if ref.is_local:
        return open_bag(Path(ref.url), progress=progress)
    if ref.storage == "mcap":
        return BagStream(ref, progress=progress)
    tmp = tempfile.TemporaryDirectory(prefix="ledyn_bag_")
    try:
        stream = RosbagsStream(ref.copy_to(Path(tmp.name)), ref.storage)
    except BaseException:
        tmp.cleanup()
        raise
    stream.report.path = ref.url
    stream.tmp = tmp                # removed by _close(), or with the stream
    return stream


class RosbagsStream:
    """One pass over a SQLite3 rosbag2 bag or a ROS 1 bag through rosbags, like ``BagStream``."""

    def __init__(self, path, storage: str):
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
        self.path = Path(path)
        self.storage = storage
        self.report = ReadReport(self.path)
        self.metadata: dict[str, dict[str, str]] = {}
        self.report.size_bytes = _size(self.path)
        default = get_typestore(Stores.ROS1_NOETIC if storage == "ros1" else Stores.ROS2_JAZZY)
        try:
            self._reader = AnyReader([self.path], default_typestore=default)
            self._reader.open()
        except Exception as exc:  # noqa: BLE001 - broad on purpose: rosbags raises its own errors (AnyReaderError,
            # ReaderError of rosbag1 and rosbag2, SerdeError, TypesysError) and lets those of its C layers
            # through (apsw's SQLite, zstd, lz4), no common base; all mean "unreadable"
            raise BagError(f"{self.path}: not a readable {storage} bag: {type(exc).__name__}: {exc}") from None
        self.connections = {c.id: c for c in self._reader.connections}

    def topics(self) -> dict[str, str]:
        return {c.topic: c.msgtype for c in self.connections.values()}

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        try:
            yield from self._read(topics)
        finally:
            self._close()

    def _read(self, topics) -> Iterator[RawMessage]:
        wanted = set(topics) if topics is not None else None
        rep = self.report
        conns = [c for c in self.connections.values() if wanted is None or c.topic in wanted]
        try:
            if conns:
                for conn, t, data in self._reader.messages(connections=conns):
                    rep.messages += 1
                    rep.per_topic[conn.topic] = rep.per_topic.get(conn.topic, 0) + 1
                    rep.first_ns = t if rep.first_ns is None else min(rep.first_ns, t)
                    rep.last_ns = t if rep.last_ns is None else max(rep.last_ns, t)
                    yield RawMessage(conn.topic, conn.msgtype, t, t, data, conn.id)
            rep.complete = True
            rep.bytes_read = rep.size_bytes
        except Exception as exc:  # noqa: BLE001 - broad on purpose, as in __init__: rosbags and its C layers
            # (apsw, zstd, lz4) raise kinds with no common base; a damaged storage ends the read, never a crash
            rep.error = f"{type(exc).__name__}: {exc}"

    def batches(self, topics: Iterable[str] | None = None) -> Iterator[RawBatch]:
        """The messages of ``messages()`` as RawBatches of up to BATCH (encoding "ros1" for a ROS 1
        bag); the report as ``messages()`` keeps it."""
        encoding = "ros1" if self.storage == "ros1" else "cdr"
        out = []
        try:
            for m in self._read(topics):
                out.append(m)
                if len(out) == BATCH:
                    yield RawBatch.of_messages(out, encoding)
                    out = []
            if out:                               # decoded while the reader is still open
                yield RawBatch.of_messages(out, encoding)
        finally:
            self._close()

    def decode(self, m: RawMessage):
        return self._reader.deserialize(m.data, m.type_name)

    def bulk_decodable(self, m: RawMessage) -> bool:
        """As ``BagStream.bulk_decodable``: a rosbag2 JointState of the standard definition."""
        from .joint_states import JOINT_STATE_TYPE, is_standard
        return self.storage != "ros1" and m.type_name == JOINT_STATE_TYPE and is_standard(self._reader.typestore)

    def _close(self) -> None:
        try:
            self._reader.close()
        except Exception:  # noqa: BLE001 - broad on purpose: closing after any failure above (whatever rosbags
            # or SQLite raised) must not replace the failure that is being reported
            pass
        tmp = getattr(self, "tmp", None)
        if tmp is not None:
            tmp.cleanup()


def _size(path: Path) -> int:
    if path.is_dir():
        return sum(f.stat().st_size for f in path.iterdir() if f.is_file())
    return os.path.getsize(path)
