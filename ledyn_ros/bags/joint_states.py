"""sensor_msgs/JointState from a bag in bulk: many messages' CDR decoded at once with numpy.

    groups, rest = decode_batch(buf, offsets, lengths)    # buf: bytes; offsets, lengths: (k,) ints
    for g in groups:           # LayoutGroup: messages with one CDR layout (same names, frame_id, counts)
        g.index, g.names, g.sec, g.nanosec, g.position, g.velocity, g.effort   # (k_g,), tuple, (k_g, m) ...
    rest                       # indices of the messages left to the per-message decoder (rosbags)

A JointState's CDR layout — where the stamp, the names and the three float64 arrays lie — follows
from a few bytes: the encapsulation (byte 1: 1 little, 0 big endian), the frame_id's and the names'
length words and bytes, and the three array counts. Messages of one length whose bytes there are
equal have one layout: it is parsed once, from the first of them (``_layout``, the rules of rosbags'
CDR deserialiser: alignment counted from the end of the 4-byte encapsulation header, strings with
their NUL, at most 3 bytes after the last field), and the stamps and arrays of all of them are read
as numpy views at its offsets (stacked rows of the buffer: a strided view where the messages lie at
a constant stride, as in an MCAP chunk of one topic, else a gather). The values are the bytes
themselves, so they equal rosbags' to the last bit, big endian too (byte-swapped into native
float64, as rosbags does).

A message whose first bytes do not parse as a JointState by those rules (truncated, garbled, an
unknown encapsulation) is not decided here: its index is in ``rest``, for the per-message decoder,
which decodes or refuses it exactly as before. Only use this where the bag's JointState definition
is sensor_msgs' own (``is_standard``): a bag may define a type of that name differently. No ROS.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
_HEADER = 4                      # the encapsulation; CDR alignment counts from its end
_TRAILING = 3                    # padding bytes after the last field that rosbags accepts


@dataclass
class LayoutGroup:
    """Messages of one layout: ``index`` into the batch (increasing), their stamps and arrays."""
    names: tuple
    frame_id: str
    index: np.ndarray           # (k,) int64
    sec: np.ndarray             # (k,) int64 (int32 in the message)
    nanosec: np.ndarray         # (k,) int64 (uint32 in the message)
    position: np.ndarray        # (k, m) float64
    velocity: np.ndarray
    effort: np.ndarray


@dataclass(frozen=True)
class _Layout:
    little: bool
    frame_id: str
    names: tuple
    arrays: tuple                # ((offset in the message, count),) * 3: position, velocity, effort
    signature: tuple             # (start, end) byte ranges that fix the layout (not: stamp, values, padding)


def _layout(row: bytes) -> _Layout | None:
    """The layout of one JointState's CDR, or None where rosbags' deserialiser would refuse it
    (or where it is anything but plain: then the per-message decoder decides)."""
    n = len(row) - _HEADER
    if n < 0 or row[0] != 0 or row[1] not in (0, 1):
        return None
    little = row[1] == 1
    u32 = struct.Struct("<I" if little else ">I")
    sig = [0, 1]

    def word(pos):               # a uint32 at ``pos`` (relative), its bytes in the signature
        if pos + 4 > n:
            raise ValueError
        sig.extend(range(_HEADER + pos, _HEADER + pos + 4))
        return u32.unpack_from(row, _HEADER + pos)[0]

    def string(pos):             # (text, end) of a CDR string at ``pos``
        size = word(pos)
        end = pos + 4 + size
        if size < 1 or end > n or row[_HEADER + end - 1] != 0:
            raise ValueError
        sig.extend(range(_HEADER + pos + 4, _HEADER + end))
        return bytes(row[_HEADER + pos + 4:_HEADER + end - 1]).decode(), end

    try:
        if n < 8:                                        # stamp: int32 sec, uint32 nanosec
            return None
        frame_id, pos = string(8)
        pos = (pos + 3) & -4
        count = word(pos)
        pos += 4
        if pos + 5 * count > n:                          # every string takes at least 5 bytes
            return None
        names = []
        for _ in range(count):
            pos = (pos + 3) & -4
            name, pos = string(pos)
            names.append(name)
        arrays = []
        for _ in range(3):
            pos = (pos + 3) & -4
            size = word(pos)
            pos += 4
            if pos + 8 * size > n:
                return None
            if size:
                pos = (pos + 7) & -8
            if pos + 8 * size > n:
                return None
            arrays.append((_HEADER + pos, size))
            pos += 8 * size
        if pos + _HEADER + _TRAILING < len(row):
            return None
    except (ValueError, UnicodeDecodeError):
        return None
    return _Layout(little, frame_id, tuple(names), tuple(arrays), _ranges(sig))


def _ranges(positions) -> tuple:
    """Sorted byte positions as maximal (start, end) ranges."""
    out = []
    for p in sorted(positions):
        if out and out[-1][1] == p:
            out[-1][1] = p + 1
        else:
            out.append([p, p + 1])
    return tuple((a, b) for a, b in out)


def _rows(buf8: np.ndarray, off: np.ndarray, length: int) -> np.ndarray:
    """(k, length) uint8: the messages at ``off`` stacked, a strided view where they lie at one
    stride (no copy), else gathered."""
    k = len(off)
    if k == 1 or (k > 1 and np.all(np.diff(off) == off[1] - off[0]) and off[1] > off[0]):
        stride = int(off[1] - off[0]) if k > 1 else length
        return np.lib.stride_tricks.as_strided(buf8[int(off[0]):], shape=(k, length), strides=(stride, 1),
                                               writeable=False)
    return buf8[off[:, None] + np.arange(length)[None, :]]


def _values(R: np.ndarray, at: int, count: int, little: bool) -> np.ndarray:
    """(k, count) native float64 of the ``count`` doubles at ``at`` of each row of ``R``."""
    raw = np.ascontiguousarray(R[:, at:at + 8 * count]).view("<f8" if little else ">f8")
    return raw.astype(np.float64)


def decode_batch(buf, offsets, lengths) -> tuple[list[LayoutGroup], np.ndarray]:
    """(groups, rest) of the messages ``buf[offsets[i]:offsets[i] + lengths[i]]``: see the module
    doc. Every index is in exactly one group's ``index`` or in ``rest`` (increasing)."""
    off = np.asarray(offsets, dtype=np.int64)
    lens = np.asarray(lengths, dtype=np.int64)
    buf8 = np.frombuffer(buf, dtype=np.uint8)
    groups: list[LayoutGroup] = []
    rest = []
    for length in np.unique(lens).tolist():
        members = np.flatnonzero(lens == length)
        R = _rows(buf8, off[members], length)
        pending = np.arange(len(members))
        while pending.size:
            first = int(pending[0])
            lay = _layout(R[first].tobytes())
            if lay is None:
                rest.append(int(members[first]))
                pending = pending[1:]
                continue
            rows = R if pending.size == len(members) else R[pending]
            same = np.ones(pending.size, dtype=bool)
            for a, b in lay.signature:
                same &= np.all(rows[:, a:b] == R[first, a:b], axis=1)
            take = pending[same]
            pending = pending[~same]
            Rt = R if take.size == len(members) else R[take]
            e = "<" if lay.little else ">"
            (pa, pn), (va, vn), (ea, en) = lay.arrays
            groups.append(LayoutGroup(lay.names, lay.frame_id, members[take],
                                      np.ascontiguousarray(Rt[:, 4:8]).view(e + "i4")[:, 0].astype(np.int64),
                                      np.ascontiguousarray(Rt[:, 8:12]).view(e + "u4")[:, 0].astype(np.int64),
                                      _values(Rt, pa, pn, lay.little), _values(Rt, va, vn, lay.little),
                                      _values(Rt, ea, en, lay.little)))
    return groups, np.array(sorted(rest), dtype=np.int64)


def decode_list(datas) -> tuple[list[LayoutGroup], np.ndarray]:
    """``decode_batch`` of a list of messages' bytes (joined into one buffer)."""
    lens = np.fromiter((len(d) for d in datas), dtype=np.int64, count=len(datas))
    offs = np.zeros(len(datas), dtype=np.int64)
    np.cumsum(lens[:-1], out=offs[1:])
    return decode_batch(b"".join(datas), offs, lens)


_STANDARD: dict = {}


def is_standard(store) -> bool:
    """Whether the rosbags typestore ``store`` defines JointState (with its Header and Time) as
    sensor_msgs does: then ``decode_batch`` gives what ``store.deserialize_cdr`` gives."""
    if not _STANDARD:
        from rosbags.typesys import Stores, get_typestore
        ref = get_typestore(Stores.ROS2_JAZZY)
        for t in (JOINT_STATE_TYPE, "std_msgs/msg/Header", "builtin_interfaces/msg/Time"):
            _STANDARD[t] = ref.fielddefs[t]
    defs = getattr(store, "fielddefs", {})
    return all(defs.get(t) == d for t, d in _STANDARD.items())
