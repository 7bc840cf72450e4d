"""Stamps: ROS time fields checked (:func:`checked_ns`), the order of one input with its
recovery from a clock that went back (:class:`StampOrder`), and the far-future check
(:func:`check_future`). Integers of nanoseconds throughout. ROS-free."""
from __future__ import annotations

from ..bags.stamps import NS_PER_S, to_ns
from .reasons import Reason, Rejected


def checked_ns(sec: int, nanosec: int, field: str) -> int:
    """``sec``/``nanosec`` of a Time or Duration as nanoseconds; raises Rejected (stamp_range) for a
    nanosec of 10⁹ or more, which would otherwise be read as extra seconds."""
    if not 0 <= nanosec < NS_PER_S:
        raise Rejected(Reason.STAMP_RANGE, f"{field}.nanosec = {nanosec} is not below 10^9")
    return to_ns(sec, nanosec)


def check_range(t_ns: int, what: str) -> None:
    """Raises Rejected (stamp_range) for a time outside a ROS time's int32 seconds."""
    if not -2**31 <= t_ns // NS_PER_S < 2**31:
        raise Rejected(Reason.STAMP_RANGE, f"{what} = {t_ns} ns is out of the range of a ROS time "
                                           "(int32 seconds)")


def check_future(t_ns: int, now_ns: int, limit_ns: int) -> None:
    """Raises Rejected (stamp_future) for a stamp more than ``limit_ns`` ahead of ``now_ns`` (the
    receive time on the node's clock; 0 or less: no clock yet); ``limit_ns`` 0: never."""
    if limit_ns > 0 and now_ns > 0 and t_ns - now_ns > limit_ns:
        raise Rejected(Reason.STAMP_FUTURE, f"stamp {t_ns} ns is {(t_ns - now_ns) * 1e-9:.3g} s ahead of the "
                                            f"node's clock (stamp_future_limit {limit_ns * 1e-9:g} s)")


class StampOrder:
    """The order check of one input, which recovers from a clock that went back.

    ``check(t_ns, allow_repeat)`` raises Rejected for a stamp before the last accepted one
    (stamp_backwards) or equal to it (stamp_repeated, unless ``allow_repeat``), and returns True
    when the stamp means the clock was reset: a step back of ``reset_step_ns`` or more (0: never),
    or the ``reset_after``-th backwards stamp in a row, each later than the one before (0: never).
    Such a stamp is accepted as the first of a new timeline. ``accept(t_ns)`` records a stamp once
    its sample has been answered: nothing rejected moves the order check.
    """

    def __init__(self, reset_step_ns: int = 0, reset_after: int = 0):
        self.reset_step_ns = int(reset_step_ns)
        self.reset_after = int(reset_after)
        self.reset()

    def reset(self):
        self.last = None
        self._run = 0              # consecutive backwards stamps, each later than the one before
        self._run_last = None

    def check(self, t_ns: int, allow_repeat: bool) -> bool:
        last = self.last
        if last is None or t_ns > last:
            return False
        if t_ns == last:
            if allow_repeat:
                return False
            raise Rejected(Reason.STAMP_REPEATED, f"stamp {t_ns} ns repeats the last one")
        if self.reset_step_ns > 0 and last - t_ns >= self.reset_step_ns:
            return True
        self._run = self._run + 1 if self._run_last is not None and t_ns > self._run_last else 1
        self._run_last = t_ns
        if self.reset_after > 0 and self._run >= self.reset_after:
            return True
        raise Rejected(Reason.STAMP_BACKWARDS, f"stamp {t_ns} ns is before the last {last} ns "
                                               f"({self._run} in a row)")

    def accept(self, t_ns: int):
        self.last = t_ns
        self._run = 0
        self._run_last = None
