"""CDR for the node's per-sample path: outputs written from a template, JointState read in place.

rclpy spends about 10 µs per message converting between Python message objects and C structs
(``benchmarks/bench_node.py``; the DDS write itself is another ~15 µs). At 1 kHz with six outputs
and one input per sample that conversion is a third of the node's CPU. The node therefore

- publishes its outputs as serialised bytes (``Publisher.publish(bytes)``), made by
  :class:`EffortStateWriter` / :class:`CommandWriter`: the message layout of a fixed joint list
  never changes, so the CDR is built once and only the stamp and the doubles are patched in;
- subscribes to ``joint_states`` with ``raw=True`` and reads the CDR with :class:`JointStateReader`,
  which caches the decoded name list by its bytes and returns the number arrays as numpy views.

The encoding is plain CDR (XCDR1) little endian, as rmw_fastrtps writes it: a 4-byte encapsulation
header (``00 01 00 00``), then the fields in order, each primitive aligned to its size (at most 8)
counted from the end of the header; a string is a uint32 length that includes the terminating NUL,
the UTF-8 bytes and the NUL; a sequence is a uint32 count and the elements. Tests compare every
byte with what rclpy and Fast DDS produce and read (``test/test_cdr.py``).

Big-endian CDR goes through ``rclpy.serialization.deserialize_message``; bytes that do not parse
as a JointState, and any other encapsulation, are rejected as ``malformed``.
"""
from __future__ import annotations

import struct

import numpy as np

from ledyn_ros.bags.stamps import NS_PER_S
from ledyn_ros.pipeline.reasons import Reason, Rejected

ENCAPSULATION_LE = b"\x00\x01\x00\x00"       # CDR_LE, options 0
_HEADER = 4                                  # alignment counts from here
_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")


def _aligned(pos: int, n: int) -> int:
    """``pos`` (absolute, in a buffer with the 4-byte header) moved up to a multiple of ``n`` in
    the CDR stream."""
    rel = pos - _HEADER
    return pos + (-rel % n)


class _Builder:
    """Appends CDR fields to a bytearray (only what the templates need)."""

    def __init__(self):
        self.buf = bytearray(ENCAPSULATION_LE)

    def pad(self, n: int):
        self.buf += b"\x00" * (_aligned(len(self.buf), n) - len(self.buf))

    def u32(self, v: int) -> int:
        self.pad(4)
        at = len(self.buf)
        self.buf += _U32.pack(v)
        return at

    def i32_u32(self, a: int, b: int) -> int:
        self.pad(4)
        at = len(self.buf)
        self.buf += _STAMP.pack(a, b)
        return at

    def string(self, s: str):
        raw = s.encode("utf-8")
        if b"\x00" in raw:
            raise ValueError(f"string {s!r} contains NUL")
        self.u32(len(raw) + 1)
        self.buf += raw + b"\x00"

    def f64_seq(self, n: int) -> int:
        """A float64 sequence of ``n`` zeros; returns the offset of its first element."""
        self.u32(n)
        if n:
            self.pad(8)
        at = len(self.buf)
        self.buf += b"\x00" * (8 * n)
        return at


class EffortStateWriter:
    """sensor_msgs/JointState with ``name`` and ``effort`` set (position, velocity empty), as bytes.

    ``render(sec, nanosec, values)`` patches the stamp and the ``len(names)`` efforts into the
    template and returns the message's CDR.
    """

    def __init__(self, names, frame_id: str = ""):
        b = _Builder()
        self._stamp_at = b.i32_u32(0, 0)
        b.string(frame_id)
        b.u32(len(names))
        for nm in names:
            b.string(nm)
        b.f64_seq(0)                              # position
        b.f64_seq(0)                              # velocity
        self._values_at = b.f64_seq(len(names))   # effort
        self._values = struct.Struct(f"<{len(names)}d")
        self._buf = b.buf
        self.n = len(names)

    def render(self, sec: int, nanosec: int, values) -> bytes:
        buf = self._buf
        _STAMP.pack_into(buf, self._stamp_at, sec, nanosec)
        self._values.pack_into(buf, self._values_at, *values)
        return bytes(buf)


class CommandWriter:
    """std_msgs/Float64MultiArray with one layout dimension (``label``, size = stride = n,
    data_offset 0) and ``n`` doubles, as bytes: what ``conversions.command_msg`` builds."""

    def __init__(self, n: int, label: str = "joints"):
        b = _Builder()
        b.u32(1)                                  # layout.dim: one MultiArrayDimension
        b.string(label)
        b.u32(n)                                  # size
        b.u32(n)                                  # stride
        b.u32(0)                                  # layout.data_offset
        self._values_at = b.f64_seq(n)            # data
        self._values = struct.Struct(f"<{n}d")
        self._buf = b.buf
        self.n = n

    def render(self, values) -> bytes:
        self._values.pack_into(self._buf, self._values_at, *values)
        return bytes(self._buf)


class JointStateView:
    """What the node reads from a sensor_msgs/JointState: stamp, names, and the three arrays
    (read-only float64 numpy arrays; empty where the message has none). ``size`` is the length of
    the message's CDR without trailing padding (what a bag should hold)."""
    __slots__ = ("sec", "nanosec", "name", "position", "velocity", "effort", "size")

    def __init__(self, sec, nanosec, name, position, velocity, effort, size):
        self.sec, self.nanosec, self.name = sec, nanosec, name
        self.position, self.velocity, self.effort, self.size = position, velocity, effort, size

    @property
    def stamp_ns(self) -> int:
        return self.sec * NS_PER_S + self.nanosec


_EMPTY = np.zeros(0)
_EMPTY.flags.writeable = False


class JointStateReader:
    """Reads sensor_msgs/JointState CDR (bytes from a ``raw=True`` subscription) into a
    :class:`JointStateView`. Raises :class:`Rejected` (``malformed``) for bytes that are no
    JointState. The last name block is kept: a stream with a fixed joint list decodes it once."""

    def __init__(self):
        self._names_at = -1
        self._names_bytes = b""
        self._names: tuple = ()

    def read(self, data: bytes) -> JointStateView:
        kind = data[:2]
        if kind == b"\x00\x01":                   # CDR little endian: what rmw_fastrtps writes here
            try:
                return self._read_le(data)
            except (struct.error, ValueError, UnicodeDecodeError) as exc:
                raise Rejected(Reason.MALFORMED, f"{len(data)} bytes that are no sensor_msgs/JointState "
                                                 f"(bad {exc or 'length'})") from None
        if kind == b"\x00\x00":                   # CDR big endian: left to rclpy
            return self._read_slow(data)
        raise Rejected(Reason.MALFORMED, f"unknown CDR encapsulation {bytes(data[:4]).hex() or 'none'}")

    def _read_le(self, data: bytes) -> JointStateView:
        end = len(data)
        sec, nanosec = _STAMP.unpack_from(data, 4)
        flen, = _U32.unpack_from(data, 12)
        p = 16 + flen
        if flen == 0 or p > end or data[p - 1] != 0:
            raise ValueError("header.frame_id")
        p = _aligned(p, 4)
        # the name block: the same bytes at the same place give the same names
        cached = self._names_bytes
        if p == self._names_at and data.startswith(cached, p):
            names = self._names
            p += len(cached)
        else:
            start = p
            count, = _U32.unpack_from(data, p)
            p += 4
            if 5 * count > end - p:               # every string takes at least 5 bytes
                raise ValueError("name count")
            out = []
            for _ in range(count):
                p = _aligned(p, 4)
                n, = _U32.unpack_from(data, p)
                p += 4 + n
                if n == 0 or p > end or data[p - 1] != 0:
                    raise ValueError("name")
                out.append(data[p - n:p - 1].decode("utf-8"))
            names = tuple(out)
            self._names_at, self._names_bytes, self._names = start, data[start:p], names
        arrays = []
        for _ in range(3):
            p = _aligned(p, 4)
            n, = _U32.unpack_from(data, p)
            p += 4
            if n == 0:
                arrays.append(_EMPTY)
                continue
            p = _aligned(p, 8)
            if 8 * n > end - p:
                raise ValueError("array length")
            arrays.append(np.frombuffer(data, dtype="<f8", count=n, offset=p))
            p += 8 * n
        return JointStateView(sec, nanosec, names, arrays[0], arrays[1], arrays[2], p)

    @staticmethod
    def _read_slow(data: bytes) -> JointStateView:
        from rclpy.serialization import deserialize_message
        from sensor_msgs.msg import JointState
        try:
            msg = deserialize_message(data, JointState)
        except Exception as exc:  # noqa: BLE001 - whatever the C layer raises for bad bytes
            raise Rejected(Reason.MALFORMED,
                           f"{len(data)} bytes that are no sensor_msgs/JointState: {exc}") from None

        def arr(v):
            return np.array(v, dtype=np.float64) if len(v) else _EMPTY
        return JointStateView(msg.header.stamp.sec, msg.header.stamp.nanosec, tuple(msg.name),
                              arr(msg.position), arr(msg.velocity), arr(msg.effort), len(data))


# ---- the sim arm's and the reference's outputs (issue 27: the live loop at 1 kHz) ----------------
def _f64_view(buf: bytearray, at: int, n: int) -> np.ndarray:
    """``n`` little-endian float64 at ``at`` of ``buf``, as a writable numpy view (the template's
    size is fixed from here on: a bytearray with a view cannot be resized)."""
    return np.frombuffer(buf, dtype="<f8", count=n, offset=at)


class JointStateWriter:
    """sensor_msgs/JointState with ``name``, ``position``, ``velocity`` and ``effort`` (each of
    ``len(names)``), as bytes: what ``conversions.state_msg`` builds, for ``sim_arm``'s
    ``joint_states`` and ``~/tracking_error``. ``render(sec, nanosec, position, velocity, effort)``."""

    def __init__(self, names, frame_id: str = ""):
        n = len(names)
        b = _Builder()
        self._stamp_at = b.i32_u32(0, 0)
        b.string(frame_id)
        b.u32(n)
        for nm in names:
            b.string(nm)
        at = (b.f64_seq(n), b.f64_seq(n), b.f64_seq(n))
        self._buf = b.buf
        # the three arrays as float64 views into the template: numpy arrays are copied in whole
        # (struct.pack of n Python floats took the sim ~4x longer)
        self._pos, self._vel, self._eff = (_f64_view(self._buf, a, n) for a in at)
        self.n = n

    def render(self, sec: int, nanosec: int, position, velocity, effort) -> bytes:
        """``ValueError`` if an array does not have ``n`` values."""
        _STAMP.pack_into(self._buf, self._stamp_at, sec, nanosec)
        self._pos[:] = position
        self._vel[:] = velocity
        self._eff[:] = effort
        return bytes(self._buf)


class ClockWriter:
    """rosgraph_msgs/Clock as bytes: ``render(sec, nanosec)``."""

    def __init__(self):
        self._buf = bytearray(ENCAPSULATION_LE + b"\x00" * 8)

    def render(self, sec: int, nanosec: int) -> bytes:
        _STAMP.pack_into(self._buf, _HEADER, sec, nanosec)
        return bytes(self._buf)


def read_clock(data: bytes) -> int:
    """The time of a rosgraph_msgs/Clock's CDR (little or big endian), in ns; ValueError for bytes
    that are no Clock."""
    if len(data) < 12 or data[0] != 0 or data[1] not in (0, 1):
        raise ValueError(f"{len(data)} bytes that are no rosgraph_msgs/Clock")
    sec, nanosec = struct.unpack_from("<iI" if data[1] else ">iI", data, _HEADER)
    return sec * NS_PER_S + nanosec


class ReferenceWriter:
    """trajectory_msgs/JointTrajectory of one point (positions, velocities, accelerations of
    ``len(names)``, no effort, ``time_from_start`` 0), as bytes: what ``conversions.reference_msg``
    builds. ``render(sec, nanosec, q, qd, qdd)``."""

    def __init__(self, names, frame_id: str = ""):
        n = len(names)
        b = _Builder()
        self._stamp_at = b.i32_u32(0, 0)
        b.string(frame_id)
        b.u32(n)
        for nm in names:
            b.string(nm)
        b.u32(1)                                  # points: one JointTrajectoryPoint
        at = (b.f64_seq(n), b.f64_seq(n), b.f64_seq(n))
        b.f64_seq(0)                              # effort
        b.i32_u32(0, 0)                           # time_from_start
        self._buf = b.buf
        self._q, self._qd, self._qdd = (_f64_view(self._buf, a, n) for a in at)
        self.n = n

    def render(self, sec: int, nanosec: int, q, qd, qdd) -> bytes:
        """``ValueError`` if an array does not have ``n`` values."""
        _STAMP.pack_into(self._buf, self._stamp_at, sec, nanosec)
        self._q[:] = q
        self._qd[:] = qd
        self._qdd[:] = qdd
        return bytes(self._buf)
