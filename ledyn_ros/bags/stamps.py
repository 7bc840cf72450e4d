"""Stamps: ``builtin_interfaces/Time`` (sec, nanosec) and integer nanoseconds, both ways.

Bags, messages and the node all carry time as integer nanoseconds; these are the only places
that convert, so no code multiplies or divides by 10⁹ itself.
"""
from __future__ import annotations

NS_PER_S = 1_000_000_000


def to_ns(sec, nanosec) -> int:
    """(sec, nanosec) -> integer nanoseconds."""
    return int(sec) * NS_PER_S + int(nanosec)


def stamp_ns(t) -> int:
    """A ``builtin_interfaces/Time`` or ``Duration`` (anything with ``sec`` and ``nanosec``, such
    as a rosbags message) -> integer nanoseconds."""
    return int(t.sec) * NS_PER_S + int(t.nanosec)


def sec_nanosec(ns) -> tuple[int, int]:
    """Integer nanoseconds -> (sec, nanosec) with 0 <= nanosec < 10⁹."""
    return divmod(int(ns), NS_PER_S)
