"""Messages <-> numpy at the edge of the node, and the checks that reject a bad message.

Every check raises :class:`Rejected` with one of the :class:`Reason` codes (the keys of the rejected
counts in diagnostics) and a detail that names the field. Nothing here holds node state except the
small caches of :class:`JointMatcher` and the :class:`AccelerationEstimator`.
"""
from __future__ import annotations

import array
import math

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import InertiaStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ledyn_ros.bags.stamps import NS_PER_S, sec_nanosec, stamp_ns, to_ns
from ledyn_ros.dynamics import PayloadError
from ledyn_ros.pipeline.reasons import Reason, Rejected


# ---- time (``stamp_ns``: Time -> ns, from ledyn_ros.bags.stamps) ----------------------------
def checked_ns(sec: int, nanosec: int, field: str) -> int:
    """``sec``/``nanosec`` of a Time or Duration as nanoseconds; raises Rejected (stamp_range) for a
    nanosec of 10⁹ or more, which would otherwise be read as extra seconds."""
    if not 0 <= nanosec < NS_PER_S:
        raise Rejected(Reason.STAMP_RANGE, f"{field}.nanosec = {nanosec} is not below 10^9")
    return to_ns(sec, nanosec)


def time_msg(ns: int) -> Time:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    sec, nanosec = sec_nanosec(ns)
    return Time(sec=sec, nanosec=nanosec)


def duration_ns(d) -> int:
    """builtin_interfaces/Duration -> integer nanoseconds."""
    return stamp_ns(d)


# ---- joints ---------------------------------------------------------------------------------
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
        if not names:
            raise Rejected(Reason.MISSING_JOINT, "message has no joint names")
        pos = {}
        for i, nm in enumerate(names):
            if nm in pos:
                raise Rejected(Reason.DUPLICATE_JOINT, f"joint '{nm}' appears twice")
            pos[nm] = i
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


def _pick(values, idx: tuple, n_names: int, field: str, empty_reason: Reason) -> list:
    """The entries ``idx`` of one array field as floats, checked for length and finiteness.
    Plain floats, not numpy: for six joints a list comprehension is several times cheaper."""
    if len(values) == 0:
        raise Rejected(empty_reason, f"{field} is empty")
    if len(values) != n_names:
        raise Rejected(Reason.LENGTH_MISMATCH, f"{field} has {len(values)} entries for {n_names} names")
    every = values.tolist() if hasattr(values, "tolist") else [float(v) for v in values]
    out = [every[i] for i in idx]
    if not all(map(math.isfinite, out)):
        raise Rejected(Reason.NON_FINITE, f"{field} contains NaN or inf")
    return out


def joint_state_lists(msg, matcher: JointMatcher) -> tuple[list, list]:
    """(q, qd) in model order, as float lists, from a sensor_msgs/JointState (or the node's
    ``cdr.JointStateView``); effort is not used and not checked."""
    idx = matcher.positions(msg.name)[1]
    n = len(msg.name)
    q = _pick(msg.position, idx, n, "position", Reason.EMPTY_POSITION)
    qd = _pick(msg.velocity, idx, n, "velocity", Reason.EMPTY_VELOCITY)
    return q, qd


def joint_state_arrays(msg, matcher: JointMatcher) -> tuple[np.ndarray, np.ndarray]:
    """:func:`joint_state_lists` as numpy arrays."""
    q, qd = joint_state_lists(msg, matcher)
    return np.array(q), np.array(qd)


def trajectory_arrays(msg, matcher: JointMatcher) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """(q, qd, qdd, time_from_start_ns) of the first point of a trajectory_msgs/JointTrajectory."""
    if len(msg.points) == 0:
        raise Rejected(Reason.NO_POINTS, "trajectory has no points")
    idx = matcher.positions(msg.joint_names)[1]
    n = len(msg.joint_names)
    p = msg.points[0]
    q = _pick(p.positions, idx, n, "points[0].positions", Reason.EMPTY_POSITION)
    qd = _pick(p.velocities, idx, n, "points[0].velocities", Reason.EMPTY_VELOCITY)
    qdd = _pick(p.accelerations, idx, n, "points[0].accelerations", Reason.EMPTY_ACCELERATION)
    d = p.time_from_start
    return np.array(q), np.array(qd), np.array(qdd), checked_ns(d.sec, d.nanosec, "points[0].time_from_start")


# ---- payload --------------------------------------------------------------------------------
def payload_arrays(msg, frames) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, COM, inertia about the COM) of a geometry_msgs/InertiaStamped given in one of ``frames``.

    Only the frame, finiteness and the sign of the mass are checked here; the physics of the
    inertia is checked by ``RobotModel.with_payload`` (see :func:`payload_reason`).
    """
    frames = tuple(frames)
    if msg.header.frame_id not in frames:
        raise Rejected(Reason.PAYLOAD_FRAME, f"frame_id '{msg.header.frame_id}' is not a frame fixed to the "
                                             f"last moving link; accepted: {', '.join(frames)}")
    i = msg.inertia
    mass = float(i.m)
    com = np.array([i.com.x, i.com.y, i.com.z], dtype=np.float64)
    inertia = np.array([[i.ixx, i.ixy, i.ixz], [i.ixy, i.iyy, i.iyz], [i.ixz, i.iyz, i.izz]], dtype=np.float64)
    if not (math.isfinite(mass) and np.all(np.isfinite(com)) and np.all(np.isfinite(inertia))):
        raise Rejected(Reason.PAYLOAD_NON_FINITE, "mass, com or inertia contains NaN or inf")
    if mass < 0:
        raise Rejected(Reason.PAYLOAD_MASS, f"mass must be >= 0, got {mass}")
    return mass, com, inertia


def payload_reason(exc: PayloadError) -> Reason:
    """The rejection reason of a PayloadError raised by ``RobotModel.with_payload``."""
    return Reason(exc.reason)


# ---- outputs --------------------------------------------------------------------------------
def float_array(values) -> array.array:
    """numpy -> the array.array('d') that message sequence fields take without a per-element check."""
    a = array.array("d")
    a.frombytes(np.ascontiguousarray(values, dtype=np.float64).tobytes())
    return a


def state_msg(stamp: Time, names: list, position=(), velocity=(), effort=()) -> JointState:
    """A sensor_msgs/JointState with the given fields (an array left out stays empty)."""
    m = JointState()
    m.header.stamp = stamp
    m.name = names
    m.position = float_array(position)
    m.velocity = float_array(velocity)
    m.effort = float_array(effort)
    return m


def effort_msg(stamp: Time, names: list, effort) -> JointState:
    """A sensor_msgs/JointState carrying only names and efforts (position and velocity empty)."""
    return state_msg(stamp, names, effort=effort)


def reference_msg(names, q, qd, qdd, stamp_ns: int, time_from_start_ns: int = 0) -> JointTrajectory:
    """A trajectory_msgs/JointTrajectory of one point (q, q̇, q̈), stamped ``stamp_ns``: the
    node's ``reference`` input."""
    msg = JointTrajectory()
    msg.header.stamp = time_msg(stamp_ns)
    msg.joint_names = list(names)
    pt = JointTrajectoryPoint()
    pt.positions = float_array(q)
    pt.velocities = float_array(qd)
    pt.accelerations = float_array(qdd)
    pt.time_from_start.sec, pt.time_from_start.nanosec = sec_nanosec(time_from_start_ns)
    msg.points = [pt]
    return msg


def payload_msg(mass: float, com=(0.0, 0.0, 0.0), inertia=None, frame_id: str = "",
                stamp_ns: int = 0) -> InertiaStamped:
    """A geometry_msgs/InertiaStamped: ``mass`` kg with its COM ``com`` and inertia about the COM
    ``inertia`` (3x3, default none) in ``frame_id``: the node's ``payload`` input."""
    I = np.zeros((3, 3)) if inertia is None else np.asarray(inertia, dtype=float)
    m = InertiaStamped()
    m.header.stamp = time_msg(stamp_ns)
    m.header.frame_id = frame_id
    m.inertia.m = float(mass)
    m.inertia.com.x, m.inertia.com.y, m.inertia.com.z = (float(c) for c in com)
    m.inertia.ixx, m.inertia.ixy, m.inertia.ixz = float(I[0, 0]), float(I[0, 1]), float(I[0, 2])
    m.inertia.iyy, m.inertia.iyz, m.inertia.izz = float(I[1, 1]), float(I[1, 2]), float(I[2, 2])
    return m


def command_msg(values, label: str = "joints") -> Float64MultiArray:
    """std_msgs/Float64MultiArray for ros2_control's JointGroupEffortController (model joint order)."""
    m = Float64MultiArray()
    n = len(values)
    m.layout.dim = [MultiArrayDimension(label=label, size=n, stride=n)]
    m.data = float_array(values)
    return m


# ---- acceleration estimate ------------------------------------------------------------------
class AccelerationEstimator:
    """q̈ from joint_states: velocities differenced over stamps, with an optional first-order low-pass.

    ``estimate(t_ns, qd)`` returns ``(qdd, estimated, pending)`` without changing the estimator;
    ``commit(pending)`` makes that sample the previous one, so a sample rejected after its estimate
    (torques that overflow) never enters it. ``update`` is both at once. qdd is a list of floats
    (qd: any sequence of floats; plain floats because for six joints they are cheaper than numpy).
    The first sample, and the first after a gap longer than ``max_dt`` seconds (0: no limit), a
    ``reset()`` or an estimate asked with ``restart=True``, has no previous velocity: it gives
    q̈ = 0 with ``estimated = False``. The low-pass (``cutoff_hz`` > 0) is
    y_k = y_{k-1} + α (x_k - y_{k-1}), α = dt / (dt + 1/(2π f_c)), started at the first difference.
    Stamps must increase (the node rejects those that do not before calling this).
    """

    def __init__(self, n: int, cutoff_hz: float = 0.0, max_dt: float = 0.0):
        self.n = n
        self.cutoff_hz = float(cutoff_hz)
        self.max_dt = float(max_dt)
        self.reset()

    def reset(self):
        self._t = None
        self._qd = None
        self._y = None

    def estimate(self, t_ns: int, qd, restart: bool = False) -> tuple[list, bool, tuple]:
        qd = qd.tolist() if hasattr(qd, "tolist") else list(qd)
        prev_t, prev_qd = (None, None) if restart else (self._t, self._qd)
        if prev_t is None:
            return [0.0] * self.n, False, (t_ns, qd, None)
        dt = (t_ns - prev_t) * 1e-9
        if dt <= 0.0 or (self.max_dt > 0.0 and dt > self.max_dt):
            return [0.0] * self.n, False, (t_ns, qd, None)
        raw = [(a - b) / dt for a, b in zip(qd, prev_qd)]
        if self.cutoff_hz <= 0.0 or self._y is None:
            y = raw
        else:
            alpha = dt / (dt + 1.0 / (2.0 * math.pi * self.cutoff_hz))
            y = [y + alpha * (x - y) for x, y in zip(raw, self._y)]
        return y, True, (t_ns, qd, y)

    def commit(self, pending: tuple):
        self._t, self._qd, self._y = pending

    def update(self, t_ns: int, qd) -> tuple[list, bool]:
        qdd, estimated, pending = self.estimate(t_ns, qd)
        self.commit(pending)
        return qdd, estimated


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
