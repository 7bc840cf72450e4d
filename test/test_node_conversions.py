"""The node's pure parts, without a ROS graph: message checks (each reason), the acceleration
estimate, the outputs' conversion, and the parameter checks."""
import math

import numpy as np
import pytest
from geometry_msgs.msg import InertiaStamped
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ledyn_ros.dynamics import coriolis_error_list, coriolis_error_pct, load_model, split_torques
from ledyn_ros.ros.conversions import (AccelerationEstimator, JointMatcher, Reason, Rejected,
                                       command_msg, effort_msg, float_array,
                                       joint_state_arrays, payload_arrays, stamp_ns, time_msg,
                                       trajectory_arrays)
from ledyn_ros.ros.inverse_dynamics_node import Arm

NAMES = ["a", "b", "c"]


def js(names, q, qd):
    m = JointState()
    m.name = list(names)
    m.position = float_array(q)
    m.velocity = float_array(qd)
    return m


def reason_of(fn, *args):
    with pytest.raises(Rejected) as info:
        fn(*args)
    return info.value.reason


def test_joint_state_matched_by_name_in_any_order_extras_ignored():
    m = js(["c", "x", "a", "b"], [3.0, 9.0, 1.0, 2.0], [30.0, 90.0, 10.0, 20.0])
    q, qd = joint_state_arrays(m, JointMatcher(NAMES))
    assert q.tolist() == [1.0, 2.0, 3.0] and qd.tolist() == [10.0, 20.0, 30.0]


@pytest.mark.parametrize("names, q, qd, reason", [
    (["a", "b", "x"], [0, 0, 0], [0, 0, 0], Reason.UNKNOWN_JOINT),
    (["a", "b"], [0, 0], [0, 0], Reason.MISSING_JOINT),
    ([], [], [], Reason.MISSING_JOINT),
    (["a", "b", "c", "a"], [0] * 4, [0] * 4, Reason.DUPLICATE_JOINT),
    (["a", "b", "c"], [0, 0], [0, 0, 0], Reason.LENGTH_MISMATCH),
    (["a", "b", "c"], [0, 0, 0], [0, 0, 0, 0], Reason.LENGTH_MISMATCH),
    (["a", "b", "c"], [], [0, 0, 0], Reason.EMPTY_POSITION),
    (["a", "b", "c"], [0, 0, 0], [], Reason.EMPTY_VELOCITY),
    (["a", "b", "c"], [0, math.nan, 0], [0, 0, 0], Reason.NON_FINITE),
    (["a", "b", "c"], [0, 0, 0], [0, -math.inf, 0], Reason.NON_FINITE),
])
def test_joint_state_rejections(names, q, qd, reason):
    m = js(names, [float(v) for v in q], [float(v) for v in qd])
    assert reason_of(joint_state_arrays, m, JointMatcher(NAMES)) == reason


def test_trajectory_first_point_and_rejections():
    m = JointTrajectory()
    m.joint_names = ["b", "a", "c"]
    assert reason_of(trajectory_arrays, m, JointMatcher(NAMES)) == Reason.NO_POINTS
    p = JointTrajectoryPoint(positions=[2.0, 1.0, 3.0], velocities=[0.2, 0.1, 0.3], accelerations=[])
    p.time_from_start.nanosec = 5
    m.points = [p, JointTrajectoryPoint()]
    assert reason_of(trajectory_arrays, m, JointMatcher(NAMES)) == Reason.EMPTY_ACCELERATION
    p.accelerations = [20.0, 10.0, 30.0]
    q, qd, qdd, from_start = trajectory_arrays(m, JointMatcher(NAMES))
    assert q.tolist() == [1, 2, 3] and qd.tolist() == [0.1, 0.2, 0.3] and qdd.tolist() == [10, 20, 30]
    assert from_start == 5


def inertia_msg(mass, com=(0, 0, 0), diag=(0, 0, 0), frame="link_6"):
    m = InertiaStamped()
    m.header.frame_id = frame
    m.inertia.m = float(mass)
    m.inertia.com.x, m.inertia.com.y, m.inertia.com.z = map(float, com)
    m.inertia.ixx, m.inertia.iyy, m.inertia.izz = map(float, diag)
    return m


@pytest.mark.parametrize("msg, reason", [
    (inertia_msg(-0.1), Reason.PAYLOAD_MASS),
    (inertia_msg(math.nan), Reason.PAYLOAD_NON_FINITE),
    (inertia_msg(1.0, com=(0, math.inf, 0)), Reason.PAYLOAD_NON_FINITE),
    (inertia_msg(1.0, frame="world"), Reason.PAYLOAD_FRAME),
    (inertia_msg(1.0, diag=(1e-3, 1e-3, 1.0)), Reason.PAYLOAD_INERTIA),
    (inertia_msg(1.0, diag=(-1e-3, 1e-3, 1e-3)), Reason.PAYLOAD_INERTIA),
])
def test_payload_rejections(msg, reason):
    arm = Arm.of(load_model("puma560"), [])
    with pytest.raises(Rejected) as info:
        mass, com, inertia = payload_arrays(msg, arm.frames)
        arm.with_payload((mass, com, inertia, msg.header.frame_id), "rigid_body")
    assert info.value.reason == reason


def test_paper_payload_uses_the_mass_only():
    bare = load_model("puma560")
    arm = Arm.of(bare, [])
    good = arm.with_payload((1.0, np.array([0.1, 0, 0]), np.eye(3) * 1e-3, "link_6"), "paper")
    q = np.full(6, 0.4)
    np.testing.assert_array_equal(split_torques(good.model, q, q, q).total,
                                  split_torques(bare.with_payload(1.0, payload_model="paper"), q, q, q).total)
    assert Arm.of(bare, ["j1", "j2", "j3", "j4", "j5", "j6"]).matcher.joint_names[0] == "j1"


def test_acceleration_estimate_first_sample_difference_gap_and_low_pass():
    est = AccelerationEstimator(2, cutoff_hz=0.0, max_dt=0.5)
    qdd, ok = est.update(1_000_000_000, np.array([1.0, 2.0]))
    assert not ok and list(qdd) == [0.0, 0.0]
    qdd, ok = est.update(1_010_000_000, np.array([1.5, 1.0]))
    assert ok and np.allclose(qdd, [50.0, -100.0], rtol=0, atol=1e-12)
    qdd, ok = est.update(2_010_000_000, np.array([0.0, 0.0]))        # a 1 s gap: start again
    assert not ok and list(qdd) == [0.0, 0.0]

    fc, dt = 10.0, 0.001
    est = AccelerationEstimator(1, cutoff_hz=fc)
    alpha = dt / (dt + 1 / (2 * np.pi * fc))
    est.update(0, np.array([0.0]))
    y, _ = est.update(1_000_000, np.array([1.0]))       # the filter starts at the first difference
    assert y[0] == pytest.approx(1000.0)
    y, _ = est.update(2_000_000, np.array([1.0]))       # raw 0: y moves by alpha towards it
    assert y[0] == pytest.approx(1000.0 * (1 - alpha))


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

