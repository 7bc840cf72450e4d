"""Messages <-> plain values at the edge of the node: the values the pipeline's session takes
(``ledyn_ros.pipeline``, where the checks and their :class:`Reason` codes live) and the messages
the node, the sim and the drivers build. Nothing here holds state.
"""
from __future__ import annotations

import array

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import InertiaStamped
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ledyn_ros.bags.stamps import sec_nanosec, stamp_ns  # noqa: F401 - stamp_ns: Time -> ns, used from here
from ledyn_ros.pipeline.reasons import Reason, Rejected  # noqa: F401 - where callers found them
from ledyn_ros.pipeline.values import payload_values, trajectory_values  # noqa: F401 - the node's decoding


# ---- messages -> values ---------------------------------------------------------------------
def time_msg(ns: int) -> Time:
    """Integer nanoseconds -> builtin_interfaces/Time."""
    sec, nanosec = sec_nanosec(ns)
    return Time(sec=sec, nanosec=nanosec)


def duration_ns(d) -> int:
    """builtin_interfaces/Duration -> integer nanoseconds."""
    return stamp_ns(d)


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
