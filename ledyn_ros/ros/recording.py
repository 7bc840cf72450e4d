"""Record ROS 2 messages into an ordinary rosbag2 MCAP bag (profile ``ros2``), with the ``mcap`` library.

    from ledyn_ros.ros.recording import BagRecorder
    rec = BagRecorder("bags", prefix="ledyn")            # bags/ledyn_<YYYYmmdd_HHMMSS_micro>/..._0.mcap
    rec.add_topic("joint_states", JointState, qos_profile_sensor_data)
    rec.write("joint_states", msg, log_time_ns, publish_time_ns)   # False + rec.error on failure
    rec.close()                                          # summary + index, then metadata.yaml

What goes into the bag is what ``ros2 bag record`` writes on Jazzy:
- one schema per type, as ``ledyn_ros.bags.definitions`` describes;
- one channel per topic, encoding ``cdr``, metadata ``offered_qos_profiles`` (rosbag2 v8 YAML) and
  ``topic_type_hash`` (RIHS01 from the type's generated description, when installed);
- messages serialised by ``rclpy.serialization.serialize_message`` (cut to their true length), or
  CDR bytes the caller already has (the node's raw input and its outputs, ``cdr.py``);
- chunks compressed (zstd, else lz4), closed by size (``chunk_size``) and by age (``chunk_seconds``,
  also when no message arrives: a background timer), so a SIGKILL loses at most about
  ``chunk_seconds`` of data; every closed chunk is flushed to the OS;
- on ``close()``: the MCAP summary and indexes, an MCAP metadata record ``rosbag2`` and a
  ``metadata.yaml`` beside the file, in the rosbag2 format ``ros2 bag info`` reads.

I/O failures (unwritable folder, disk full) never raise: ``error`` says what happened, ``write``
returns False from then on, and the caller keeps running.
"""
from __future__ import annotations

import datetime as _dt
import errno
import os
import threading
import time
from pathlib import Path
from typing import Any, Iterable

import yaml
from mcap.writer import CompressionType, Writer
from rclpy.serialization import serialize_message

from ..bags.definitions import (MESSAGE_ENCODING, PROFILE, ROS_DISTRO, ROSBAG2_VERSION,  # noqa: F401
                                SCHEMA_ENCODING, SEPARATOR, RecordingError, message_definition,
                                type_hash, type_name_of)
from ..bags.metadata import TopicInfo, bagfile_information, metadata_yaml
from ..bags.stamps import sec_nanosec

# RMW_DURATION_INFINITE as rosbag2 (v8) writes it
_INFINITE = {"sec": 9223372036, "nsec": 854775807}


# ----------------------------------------------------------------------------------------------
# What rclpy's serialisation leaves behind
# ----------------------------------------------------------------------------------------------

class _CdrLength:
    """The true length of a CDR buffer from ``serialize_message``.

    With these rclpy/rmw_fastrtps wheels, ``serialize_message`` returns the *estimated* (upper
    bound) size, so a buffer can end in a few bytes of uninitialised memory after the message.
    ``rclpy.serialization.deserialize_message`` ignores them, but other readers (rosbags) reject
    the message as "size mismatch", and they leak heap bytes into the bag. The length is measured
    with rosbags' size walker for the type (no CDR is written here) and the tail dropped.
    """

    def __init__(self):
        self._store = None
        self._bad: set[str] = set()

    def _typestore(self):
        if self._store is None:
            from rosbags.typesys import Stores, get_typestore
            self._store = get_typestore(Stores.ROS2_JAZZY)
        return self._store

    def trim(self, type_name: str, data: bytes) -> bytes:
        if type_name in self._bad or len(data) < 8 or data[1] != 1:
            return data
        try:
            store = self._typestore()
            if type_name not in store.fielddefs:
                from rosbags.typesys import get_types_from_msg
                store.register(get_types_from_msg(message_definition(type_name), type_name))
            ipos, _ = store.get_msgdef(type_name).getsize_cdr_to_ros1(memoryview(data)[4:], 0, None, 0, store)
        except Exception:  # noqa: BLE001 - an unknown layout: keep rclpy's bytes as they are
            self._bad.add(type_name)
            return data
        end = 4 + int(ipos)
        return data[:end] if 0 < end < len(data) else data


_CDR = _CdrLength()


# ----------------------------------------------------------------------------------------------
# QoS as rosbag2 writes it
# ----------------------------------------------------------------------------------------------

def _duration_dict(d) -> dict[str, int]:
    ns = int(getattr(d, "nanoseconds", 0) or 0)
    if ns <= 0 or ns >= 9223372036854775807:
        return dict(_INFINITE)        # unspecified = the rmw default, infinite
    sec, nsec = sec_nanosec(ns)
    return {"sec": sec, "nsec": nsec}


def qos_to_dict(qos) -> dict[str, Any]:
    """One rclpy QoSProfile (or a bare history depth) as a rosbag2 v8 QoS mapping."""
    from rclpy.qos import QoSProfile
    if isinstance(qos, int) and not isinstance(qos, bool):
        qos = QoSProfile(depth=qos)
    if not isinstance(qos, QoSProfile):
        raise RecordingError(f"qos_profile must be an rclpy QoSProfile or a depth, got {type(qos).__name__}")
    # SYSTEM_DEFAULT (0) as the rmw resolves it for an offered profile: keep last, reliable,
    # volatile, automatic liveliness -- what a publisher reports through the graph.
    return {
        "history": int(qos.history) or 1,
        "depth": int(qos.depth),
        "reliability": int(qos.reliability) or 1,
        "durability": int(qos.durability) or 2,
        "deadline": _duration_dict(qos.deadline),
        "lifespan": _duration_dict(qos.lifespan),
        "liveliness": int(qos.liveliness) or 1,
        "liveliness_lease_duration": _duration_dict(qos.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": bool(qos.avoid_ros_namespace_conventions),
    }


def offered_qos_yaml(profiles) -> str:
    """The ``offered_qos_profiles`` string: a YAML list of QoS mappings ("" for none)."""
    if profiles is None:
        return ""
    if not isinstance(profiles, (list, tuple)):
        profiles = [profiles]
    dicts = [qos_to_dict(p) for p in profiles]
    if not dicts:
        return ""
    return yaml.safe_dump(dicts, default_flow_style=False, sort_keys=False).strip()


# ----------------------------------------------------------------------------------------------
# The recorder
# ----------------------------------------------------------------------------------------------

def _compression() -> CompressionType:
    try:
        import zstandard  # noqa: F401
        return CompressionType.ZSTD
    except ImportError:
        return CompressionType.LZ4


class _Topic:
    __slots__ = ("name", "type_name", "msg_type", "channel_id", "qos_yaml", "count")

    def __init__(self, name, type_name, msg_type, channel_id, qos_yaml):
        self.name, self.type_name, self.msg_type = name, type_name, msg_type
        self.channel_id, self.qos_yaml, self.count = channel_id, qos_yaml, 0


class BagRecorder:
    """One new rosbag2 MCAP bag, written as messages come. Thread-safe; never raises for I/O."""

    def __init__(self, bag_dir: str = "bags", prefix: str = "ledyn", chunk_size: int = 256 * 1024,
                 chunk_seconds: float = 0.5, logger=None):
        self.error: str | None = None
        self.counts: dict[str, int] = {}
        self._logger = logger
        self._lock = threading.RLock()
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._metadata: dict[str, dict[str, str]] = {}
        self._writer: Writer | None = None
        self._stream = None
        self._closed = False
        self._failed = False
        self._start_ns: int | None = None
        self._end_ns: int | None = None
        self._chunk_size = max(1024, int(chunk_size))
        self._chunk_seconds = max(0.01, float(chunk_seconds))
        self._chunk_opened: float | None = None     # monotonic time of the open chunk's first message
        self._chunk_bytes = 0
        self._compression = _compression()
        stamp = _dt.datetime.now().strftime("%Y%m%d_%H%M%S_%f")
        name = f"{prefix}_{stamp}"
        self.path = Path(bag_dir) / name
        self.mcap_path = self.path / f"{name}_0.mcap"
        self._stop = threading.Event()
        self._flusher: threading.Thread | None = None
        try:
            Path(bag_dir).mkdir(parents=True, exist_ok=True)
            self.path.mkdir(exist_ok=False)             # refuse an existing bag folder
            self._stream = open(self.mcap_path, "xb")  # and never overwrite a file
            self._writer = Writer(self._stream, chunk_size=self._chunk_size,
                                  compression=self._compression)
            self._writer.start(profile=PROFILE, library="ledyn_ros BagRecorder (mcap-python)")
            self._stream.flush()
        except FileExistsError:
            self._fail(f"bag {self.path} already exists; refusing to overwrite or append to it")
        except OSError as exc:
            self._fail(f"cannot create bag {self.path}: {exc.strerror or exc}")
        if not self._failed:
            self._flusher = threading.Thread(target=self._flush_loop, name="bag-chunk-flusher",
                                             daemon=True)
            self._flusher.start()
            self._log("info", f"recording to {self.path}")

    # -- public -------------------------------------------------------------------------------
    @property
    def ok(self) -> bool:
        """True while the bag is open and writable."""
        return not self._failed and not self._closed

    def add_metadata(self, name: str, data: dict[str, str]) -> bool:
        """An MCAP metadata record (also kept for metadata.yaml's ``custom_data``)."""
        with self._lock:
            if not self.ok:
                return False
            try:
                clean = {str(k): str(v) for k, v in dict(data).items()}
                self._writer.add_metadata(str(name), clean)
                self._metadata[str(name)] = clean
                return True
            except OSError as exc:
                self._fail(f"writing metadata to {self.mcap_path} failed: {exc.strerror or exc}")
            except (TypeError, ValueError) as exc:
                self._note(f"metadata {name!r} refused: {exc}")
            return False

    def add_topic(self, topic: str, msg_type, qos_profile=None) -> bool:
        """Register a topic once (again: no-op). ``qos_profile``: the offered QoS (a QoSProfile, a
        list of them - one per publisher, as rosbag2 records - or None)."""
        with self._lock:
            if topic in self._topics:
                return True
            if not self.ok:
                return False
            try:
                type_name = type_name_of(msg_type)
                qos_yaml = offered_qos_yaml(qos_profile)
                schema_id = self._schemas.get(type_name)
                if schema_id is None:
                    definition = message_definition(type_name)
                    schema_id = self._writer.register_schema(type_name, SCHEMA_ENCODING,
                                                             definition.encode("utf-8"))
                    self._schemas[type_name] = schema_id
                meta = {"offered_qos_profiles": qos_yaml}
                digest = type_hash(type_name)
                if digest:
                    meta["topic_type_hash"] = digest
                channel_id = self._writer.register_channel(topic, MESSAGE_ENCODING, schema_id, meta)
            except OSError as exc:
                self._fail(f"writing to {self.mcap_path} failed: {exc.strerror or exc}")
                return False
            except RecordingError as exc:
                self._note(f"topic {topic!r} not recorded: {exc}")
                return False
            cls = msg_type if isinstance(msg_type, type) else None
            self._topics[topic] = _Topic(topic, type_name, cls, channel_id, qos_yaml)
            self.counts[topic] = 0
            return True

    def write(self, topic: str, msg, log_time_ns: int, publish_time_ns: int) -> bool:
        """Serialise and append one message. False (and ``error`` set) when it was not written."""
        with self._lock:
            if not self.ok:
                return False
            t = self._topics.get(topic)
            if t is None:
                if isinstance(msg, (bytes, bytearray)) or not self.add_topic(topic, type(msg), None):
                    self._note(f"write to unknown topic {topic!r}: call add_topic first")
                    return False
                t = self._topics[topic]
            try:
                if isinstance(msg, (bytes, bytearray, memoryview)):
                    data = bytes(msg)
                else:
                    if t.msg_type is not None and not isinstance(msg, t.msg_type):
                        self._note(f"topic {topic!r} is {t.type_name}, got {type(msg).__name__}")
                        return False
                    data = _CDR.trim(t.type_name, serialize_message(msg))
                log_time_ns, publish_time_ns = int(log_time_ns), int(publish_time_ns)
                if log_time_ns < 0 or publish_time_ns < 0:
                    raise ValueError("times must be >= 0 ns")
            except (TypeError, ValueError, AttributeError) as exc:
                self._note(f"message on {topic!r} not recorded: {exc}")
                return False
            try:
                self._writer.add_message(t.channel_id, log_time_ns, data, publish_time_ns,
                                         sequence=t.count)
                now = time.monotonic()
                if self._chunk_opened is None:
                    self._chunk_opened = now
                self._chunk_bytes += len(data) + 31
                if self._chunk_bytes > self._chunk_size:
                    # the writer has just closed a chunk by size (or is about to): restart the clock
                    self._chunk_bytes = 0
                    self._chunk_opened = now
                elif now - self._chunk_opened >= self._chunk_seconds:
                    self._flush_chunk()
            except OSError as exc:
                self._fail(f"writing to {self.mcap_path} failed: {exc.strerror or exc}"
                           + (" (disk full)" if exc.errno == errno.ENOSPC else ""))
                return False
            t.count += 1
            self.counts[topic] = t.count
            self._start_ns = log_time_ns if self._start_ns is None else min(self._start_ns, log_time_ns)
            self._end_ns = log_time_ns if self._end_ns is None else max(self._end_ns, log_time_ns)
            return True

    def flush(self) -> bool:
        """Close the open chunk now and hand everything to the OS."""
        with self._lock:
            if not self.ok:
                return False
            try:
                self._flush_chunk()
                return True
            except OSError as exc:
                self._fail(f"writing to {self.mcap_path} failed: {exc.strerror or exc}")
                return False

    def close(self) -> bool:
        """Finish the bag: last chunk, summary, indexes, metadata.yaml. Idempotent."""
        self._stop.set()
        if self._flusher is not None and self._flusher is not threading.current_thread():
            self._flusher.join(timeout=5.0)
        with self._lock:
            if self._closed:
                return self.error is None
            self._closed = True
            ok = not self._failed
            if self._writer is not None and not self._failed:
                try:
                    self._writer.add_metadata("rosbag2", {"serialized_metadata": self._metadata_yaml(inner=True)})
                    self._writer.finish()
                    self._stream.flush()
                    os.fsync(self._stream.fileno())
                except OSError as exc:
                    self._fail(f"finishing {self.mcap_path} failed: {exc.strerror or exc}")
                    ok = False
            if self._stream is not None:
                try:
                    self._stream.close()
                except OSError as exc:
                    if ok:
                        self._fail(f"closing {self.mcap_path} failed: {exc.strerror or exc}")
                    ok = False
            if self._writer is not None:
                try:   # also after a failure: describe what is there, for `ros2 bag info`/reindex
                    tmp = self.path / "metadata.yaml.tmp"
                    tmp.write_text(self._metadata_yaml(inner=False), encoding="utf-8")
                    os.replace(tmp, self.path / "metadata.yaml")
                except OSError as exc:
                    if ok:
                        self._fail(f"writing {self.path / 'metadata.yaml'} failed: {exc.strerror or exc}")
                    ok = False
            if ok:
                total = sum(self.counts.values())
                self._log("info", f"bag closed: {self.path} ({total} messages)")
            return ok

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- internals ----------------------------------------------------------------------------
    def _flush_chunk(self) -> None:
        self._writer.flush()           # finalises the open chunk (if any) and flushes the stream
        self._chunk_opened = None
        self._chunk_bytes = 0

    def _flush_loop(self) -> None:
        period = min(0.1, self._chunk_seconds / 4.0)
        while not self._stop.wait(period):
            with self._lock:
                if not self.ok or self._chunk_opened is None:
                    continue
                if time.monotonic() - self._chunk_opened >= self._chunk_seconds:
                    try:
                        self._flush_chunk()
                    except OSError as exc:
                        self._fail(f"writing to {self.mcap_path} failed: {exc.strerror or exc}"
                                   + (" (disk full)" if exc.errno == errno.ENOSPC else ""))

    def _metadata_yaml(self, inner: bool) -> str:
        topics = [TopicInfo(t.name, t.type_name, t.qos_yaml, type_hash(t.type_name), t.count)
                  for t in self._topics.values()]
        info = bagfile_information(topics, self._start_ns, self._end_ns, self.mcap_path.name, self._metadata)
        return metadata_yaml(info, inner)

    def _fail(self, message: str) -> None:
        if not self._failed:
            self._failed = True
            self.error = message
            self._log("error", message)

    def _note(self, message: str) -> None:
        self.error = message
        self._log("warn", message)

    def _log(self, level: str, message: str) -> None:
        if self._logger is None:
            return
        try:
            fn = getattr(self._logger, level, None) or getattr(self._logger, "warning", None)
            if fn is None and level == "warn":
                fn = getattr(self._logger, "warning", None)
            if fn is not None:
                fn(message)
        except Exception:  # noqa: BLE001 - a logger must never take the recorder down
            pass


def record_topics_iter(names: Iterable[str]) -> list[str]:
    """Topic names from a command line or parameter, each once, order kept (blank ones dropped)."""
    out: list[str] = []
    for n in names:
        for part in str(n).split(","):
            part = part.strip()
            if part and part not in out:
                out.append(part)
    return out
