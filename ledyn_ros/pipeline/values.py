"""Plain values out of anything shaped like the ROS messages the session takes (rclpy's message
objects, mcap_ros2's or rosbags' decoded ones): read by attribute, no message type imported. The
node's edge (``ros.conversions``) and the analysis read a message the same way."""
from __future__ import annotations

from .payload import inertia_of
from .reasons import Reason, Rejected
from .timeline import checked_ns


def header_ns(msg) -> int:
    """The header stamp of a message in ns; raises Rejected (stamp_range)."""
    return checked_ns(msg.header.stamp.sec, msg.header.stamp.nanosec, "header.stamp")


def trajectory_values(msg) -> tuple:
    """(stamp ns, time_from_start ns, joint names, positions, velocities, accelerations) of the
    first point of a trajectory_msgs/JointTrajectory, for ``Session.reference``; raises Rejected
    (stamp_range, no_points)."""
    stamp = header_ns(msg)
    if len(msg.points) == 0:
        raise Rejected(Reason.NO_POINTS, "trajectory has no points")
    p = msg.points[0]
    d = p.time_from_start
    return (stamp, checked_ns(d.sec, d.nanosec, "points[0].time_from_start"), msg.joint_names,
            p.positions, p.velocities, p.accelerations)


def payload_values(msg) -> tuple:
    """(mass, com (3 floats), inertia about the COM (9 floats), frame_id) of a
    geometry_msgs/InertiaStamped, for ``Session.set_payload`` (which checks them)."""
    i = msg.inertia
    return (float(i.m), (float(i.com.x), float(i.com.y), float(i.com.z)),
            tuple(float(v) for v in inertia_of(i.ixx, i.ixy, i.ixz, i.iyy, i.iyz, i.izz)),
            str(msg.header.frame_id))
