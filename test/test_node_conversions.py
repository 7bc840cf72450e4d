"""The node's message edge without a ROS graph: messages decoded into the session's plain values
and the outputs' conversion. (The rules themselves: test_pipeline_rules.py, test_pipeline_session.py.)"""
import math

import numpy as np
import pytest
from geometry_msgs.msg import InertiaStamped
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ledyn_ros.dynamics import coriolis_error_list, coriolis_error_pct, load_model, split_torques
from ledyn_ros.pipeline.reasons import Reason, Rejected
from ledyn_ros.ros.conversions import (command_msg, effort_msg, payload_values, stamp_ns, time_msg,
                                       trajectory_values)


def test_trajectory_values_of_the_first_point():
    m = JointTrajectory()
    m.joint_names = ["b", "a", "c"]
    m.header.stamp.sec = 2
    with pytest.raises(Rejected) as info:
        trajectory_values(m)
    assert info.value.reason is Reason.NO_POINTS
    p = JointTrajectoryPoint(positions=[2.0, 1.0, 3.0], velocities=[0.2, 0.1, 0.3], accelerations=[20.0])
    p.time_from_start.nanosec = 5
    m.points = [p, JointTrajectoryPoint()]
    t, from_start, names, q, qd, qdd = trajectory_values(m)
    assert (t, from_start, list(names), list(q), list(qdd)) == (2_000_000_000, 5, ["b", "a", "c"], [2, 1, 3], [20])
    p.time_from_start.nanosec = 1_000_000_000
    with pytest.raises(Rejected) as info:
        trajectory_values(m)
    assert info.value.reason is Reason.STAMP_RANGE and "time_from_start" in info.value.detail


def test_payload_values_of_a_message():
    m = InertiaStamped()
    m.header.frame_id = "tool0"
    m.inertia.m = 1.5
    m.inertia.com.z = 0.1
    m.inertia.ixx, m.inertia.ixy, m.inertia.ixz, m.inertia.iyy, m.inertia.iyz, m.inertia.izz = 1, 2, 3, 4, 5, 6
    assert payload_values(m) == (1.5, (0.0, 0.0, 0.1), (1, 2, 3, 2, 4, 5, 3, 5, 6), "tool0")


def test_outputs_conversion_and_the_nodes_metric_is_the_cores(rng):
    model = load_model("stanford")
    s = split_torques(model, *(rng.uniform(-1, 1, 6) for _ in range(3)))
    assert coriolis_error_list(s.coriolis.tolist(), s.total.tolist()) == coriolis_error_pct(s).tolist()
    np.testing.assert_allclose(coriolis_error_pct(s), np.abs(s.coriolis / s.total) * 100, rtol=1e-15)
    zero = type(s)(np.zeros(3), np.array([0.0, 1.0, -1.0]), np.zeros(3), np.array([0.0, 0.0, -4.0]))
    assert coriolis_error_pct(zero).tolist() == [0.0, math.inf, 25.0] == coriolis_error_list(zero.coriolis,
                                                                                              zero.total)
    m = effort_msg(time_msg(1_500_000_007), ["a", "b"], np.array([1.0, -2.0]))
    assert stamp_ns(m.header.stamp) == 1_500_000_007 and list(m.effort) == [1.0, -2.0]
    assert list(command_msg(np.array([3.0, 4.0])).data) == [3.0, 4.0]

