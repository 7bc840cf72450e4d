"""Joints of a state matched to the model's, on plain values: name lists, float sequences.

:class:`JointMatcher` finds where each of the model's joints sits in a message's name list (any
order, extras ignored); :class:`PresentMatcher` the joints a chain holds off it, any of them
absent; :func:`pick` takes and checks one array field; :class:`FullStates` is the session's
joint-state step of today: one message, positions and velocities of every joint. ROS-free.
"""
from __future__ import annotations

import math

import numpy as np

from .reasons import Reason, Rejected


def name_positions(names) -> dict:
    """{name: its index} of a message's joint names; raises Rejected when there are none or one
    appears twice."""
    if not names:
        raise Rejected(Reason.MISSING_JOINT, "message has no joint names")
    pos = {}
    for i, nm in enumerate(names):
        if nm in pos:
            raise Rejected(Reason.DUPLICATE_JOINT, f"joint '{nm}' appears twice")
        pos[nm] = i
    return pos


class JointMatcher:
    """Where each of the model's joints sits in a message's name list (any order, extras ignored).

    ``joint_names`` are the names in model order. The index array for a given name list is cached,
    so a stream with a fixed layout pays for the matching once.
    """
    CACHE_SIZE = 32

    def __init__(self, joint_names):
        self.joint_names = tuple(joint_names)
        self._cache: dict[tuple, tuple] = {}

    def index(self, names) -> np.ndarray:
        return self.positions(names)[0]

    def positions(self, names) -> tuple:
        """(index array, the same as a tuple of ints) of ``names``; raises Rejected."""
        key = tuple(names)
        hit = self._cache.get(key)
        if hit is None:
            idx = self._match(key)
            hit = (idx, tuple(idx.tolist()))
            if len(self._cache) >= self.CACHE_SIZE:
                self._cache.clear()
            self._cache[key] = hit
        return hit

    def _match(self, names: tuple) -> np.ndarray:
        pos = name_positions(names)
        missing = [nm for nm in self.joint_names if nm not in pos]
        if missing:
            unknown = [nm for nm in names if nm not in self.joint_names]
            if unknown:
                raise Rejected(Reason.UNKNOWN_JOINT, f"unknown joint(s) {unknown}, missing {missing}")
            raise Rejected(Reason.MISSING_JOINT, f"missing joint(s) {missing}")
        return np.array([pos[nm] for nm in self.joint_names], dtype=np.intp)


class PresentMatcher:
    """Where those of ``joint_names`` that a message carries sit in its name list (any may be
    absent: the joints a chain holds off it); cached per name list like :class:`JointMatcher`."""
    CACHE_SIZE = 32

    def __init__(self, joint_names):
        self.joint_names = tuple(joint_names)
        self._wanted = frozenset(self.joint_names)
        self._cache: dict[tuple, tuple] = {}

    def pairs(self, names) -> tuple:
        """((name, index in ``names``), ...) of the joints present."""
        key = tuple(names)
        hit = self._cache.get(key)
        if hit is None:
            hit = tuple((nm, i) for i, nm in enumerate(key) if nm in self._wanted)
            if len(self._cache) >= self.CACHE_SIZE:
                self._cache.clear()
            self._cache[key] = hit
        return hit


def pick(values, idx: tuple, n_names: int, field: str, empty_reason: Reason) -> list:
    """The entries ``idx`` of one array field as floats, checked for length and finiteness.
    Plain floats, not numpy: for six joints a list comprehension is several times cheaper."""
    if len(values) == 0:
        raise Rejected(empty_reason, f"{field} is empty")
    if len(values) != n_names:
        raise Rejected(Reason.LENGTH_MISMATCH, f"{field} has {len(values)} entries for {n_names} names")
    if hasattr(values, "tolist"):           # numpy (the node's CDR view): one conversion
        every = values.tolist()
        out = [every[i] for i in idx]
    else:                                   # a sequence (decoded bags): only the entries used
        out = [float(values[i]) for i in idx]
    if not all(map(math.isfinite, out)):
        raise Rejected(Reason.NON_FINITE, f"{field} contains NaN or inf")
    return out


def state_lists(names, position, velocity, matcher: JointMatcher) -> tuple[list, list]:
    """(q, qd) in model order, as float lists, from one state's name list and arrays (any
    sequences of floats); raises Rejected."""
    idx = matcher.positions(names)[1]
    n = len(names)
    return (pick(position, idx, n, "position", Reason.EMPTY_POSITION),
            pick(velocity, idx, n, "velocity", Reason.EMPTY_VELOCITY))


def point_lists(names, positions, velocities, accelerations, matcher: JointMatcher) -> tuple[list, list, list]:
    """(q, qd, qdd) in model order of one trajectory point; raises Rejected."""
    idx = matcher.positions(names)[1]
    n = len(names)
    return (pick(positions, idx, n, "points[0].positions", Reason.EMPTY_POSITION),
            pick(velocities, idx, n, "points[0].velocities", Reason.EMPTY_VELOCITY),
            pick(accelerations, idx, n, "points[0].accelerations", Reason.EMPTY_ACCELERATION))


class FullStates:
    """The session's joint-state step as it is today: every message carries every joint of the
    model with positions and velocities. ``take(t_ns, names, position, velocity, t_rx_ns)``
    returns (t_ns, q, qd) in model order or raises Rejected; a step that assembles joints over
    several messages returns None for "not complete yet" (the session then answers nothing).
    ``t_ns`` 0 (an unstamped message) stands for the receive time."""

    def __init__(self, joint_names):
        self.matcher = JointMatcher(joint_names)

    def take(self, t_ns: int, names, position, velocity, t_rx_ns: int):
        q, qd = state_lists(names, position, velocity, self.matcher)
        return (t_ns or t_rx_ns), q, qd

    def reset(self) -> None:
        """A new timeline (clock reset, new model): nothing is kept between messages here."""
