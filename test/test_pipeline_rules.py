"""The node's rules on plain values, in-process and without ROS (``ledyn_ros.pipeline``): joint
matching (each reason), stamps and clock resets, payload checks and frames, the acceleration
estimate, the model's limits."""
import math

import numpy as np
import pytest

from ledyn_ros.dynamics import load_model, split_torques
from ledyn_ros.pipeline.acceleration import AccelerationEstimator
from ledyn_ros.pipeline.arm import Arm, ConfigError
from ledyn_ros.pipeline.joints import FullStates, JointMatcher, PresentMatcher, point_lists, state_lists
from ledyn_ros.pipeline.limits import Limits
from ledyn_ros.pipeline.payload import checked_payload, payload_frames
from ledyn_ros.pipeline.reasons import Reason, Rejected
from ledyn_ros.pipeline.timeline import StampOrder, check_future, checked_ns

NAMES = ["a", "b", "c"]
SEC = 1_000_000_000


def reason_of(fn, *args):
    with pytest.raises(Rejected) as info:
        fn(*args)
    return info.value.reason


# ---- joints -------------------------------------------------------------------------------------
def test_joint_state_matched_by_name_in_any_order_extras_ignored():
    q, qd = state_lists(["c", "x", "a", "b"], np.array([3.0, 9.0, 1.0, 2.0]), [30.0, 90.0, 10.0, 20.0],
                        JointMatcher(NAMES))
    assert q == [1.0, 2.0, 3.0] and qd == [10.0, 20.0, 30.0]
    assert FullStates(NAMES).take(0, ["b", "a", "c"], [2.0, 1.0, 3.0], [0.0] * 3, 77) == (77, [1.0, 2.0, 3.0],
                                                                                       [0.0] * 3)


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
    assert reason_of(state_lists, names, np.array(q, float), np.array(qd, float), JointMatcher(NAMES)) == reason


def test_trajectory_point_and_rejections():
    m = JointMatcher(NAMES)
    assert reason_of(point_lists, ["b", "a", "c"], [2.0, 1.0, 3.0], [0.2, 0.1, 0.3], [], m) == \
        Reason.EMPTY_ACCELERATION
    q, qd, qdd = point_lists(["b", "a", "c"], [2.0, 1.0, 3.0], [0.2, 0.1, 0.3], [20.0, 10.0, 30.0], m)
    assert q == [1, 2, 3] and qd == [0.1, 0.2, 0.3] and qdd == [10, 20, 30]


def test_held_joints_present_in_any_order():
    assert PresentMatcher(["f1", "f2"]).pairs(["a", "f2", "b"]) == (("f2", 1),)


# ---- stamps -------------------------------------------------------------------------------------
def test_invalid_nanosec_is_rejected():
    assert checked_ns(3, 999_999_999, "header.stamp") == 3 * SEC + 999_999_999
    with pytest.raises(Rejected) as exc:
        checked_ns(3, 1_500_000_000, "header.stamp")
    assert exc.value.reason is Reason.STAMP_RANGE and "header.stamp.nanosec" in exc.value.detail


def test_future_stamps_against_the_receive_time():
    check_future(70 * SEC, 10 * SEC, 60 * SEC)                         # exactly the limit: taken
    assert reason_of(check_future, 70 * SEC + 1, 10 * SEC, 60 * SEC) is Reason.STAMP_FUTURE
    check_future(10**18, 0, 60 * SEC)                                  # no clock yet (sim time at 0)
    check_future(10**18, SEC, 0)                                       # 0: off


def test_stamp_order_recovers_from_a_jump_and_from_a_run_backwards():
    order = StampOrder(reset_step_ns=SEC, reset_after=3)
    order.accept(100 * SEC)
    assert order.check(50 * SEC, allow_repeat=False) is True           # a step back of >= 1 s: a reset
    with pytest.raises(Rejected) as exc:
        order.check(100 * SEC, allow_repeat=False)
    assert exc.value.reason is Reason.STAMP_REPEATED
    assert order.check(100 * SEC, allow_repeat=True) is False
    # small steps back: rejected, and the third in a row (each later than the one before) restarts
    for i, t in enumerate((100 * SEC - 900, 100 * SEC - 800)):
        with pytest.raises(Rejected) as exc:
            order.check(t, allow_repeat=False)
        assert exc.value.reason is Reason.STAMP_BACKWARDS and f"({i + 1} in a row)" in exc.value.detail
    assert order.check(100 * SEC - 700, allow_repeat=False) is True
    order.accept(100 * SEC - 700)
    assert order.last == 100 * SEC - 700
    # a run that is not in order among itself starts counting again
    order.accept(200 * SEC)
    for t in (200 * SEC - 500, 200 * SEC - 600, 200 * SEC - 550):
        with pytest.raises(Rejected):
            order.check(t, allow_repeat=False)
    never = StampOrder(0, 0)
    never.accept(100 * SEC)
    for _ in range(50):
        with pytest.raises(Rejected):
            never.check(1, allow_repeat=False)


# ---- acceleration -------------------------------------------------------------------------------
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


def test_an_estimate_not_committed_leaves_the_estimator_as_it_was():
    est = AccelerationEstimator(2)
    est.update(0, [0.0, 0.0])
    qdd, ok, pending = est.estimate(SEC // 100, [1e200, 1e200])         # then rejected by the node
    assert ok and qdd[0] > 1e200
    qdd, ok, pending = est.estimate(SEC // 50, [1.0, 2.0])
    assert ok and qdd == pytest.approx([50.0, 100.0])                    # against the first, not the rejected
    est.commit(pending)
    qdd, ok, _ = est.estimate(SEC // 50 + SEC // 100, [1.0, 2.0], restart=True)
    assert not ok and qdd == [0.0, 0.0]


# ---- payload ------------------------------------------------------------------------------------
def diag(a, b, c):
    return np.diag([float(a), float(b), float(c)])


@pytest.mark.parametrize("mass, com, inertia, frame, reason", [
    (-0.1, (0, 0, 0), diag(0, 0, 0), "link_6", Reason.PAYLOAD_MASS),
    (math.nan, (0, 0, 0), diag(0, 0, 0), "link_6", Reason.PAYLOAD_NON_FINITE),
    (1.0, (0, math.inf, 0), diag(0, 0, 0), "link_6", Reason.PAYLOAD_NON_FINITE),
    (1.0, (0, 0, 0), diag(0, 0, 0), "world", Reason.PAYLOAD_FRAME),
    (1.0, (0, 0, 0), diag(1e-3, 1e-3, 1.0), "link_6", Reason.PAYLOAD_INERTIA),
    (1.0, (0, 0, 0), diag(-1e-3, 1e-3, 1e-3), "link_6", Reason.PAYLOAD_INERTIA),
])
def test_payload_rejections(mass, com, inertia, frame, reason):
    arm = Arm.of(load_model("puma560"), [])
    with pytest.raises(Rejected) as info:
        arm.with_payload(checked_payload(mass, com, inertia, frame, arm.frames), "rigid_body")
    assert info.value.reason == reason


def test_payload_frames_of_the_node_and_of_other_recorders():
    m = load_model("puma560")
    assert payload_frames(m) == ("link_6", "link_6_frame")
    assert payload_frames(m, empty_frame=True) == ("", "link_6", "link_6_frame")
    assert checked_payload(1.0, (0, 0, 0), [0.0] * 9, "link_6", payload_frames(m))[2].shape == (3, 3)


def test_paper_payload_uses_the_mass_only():
    bare = load_model("puma560")
    arm = Arm.of(bare, [])
    good = arm.with_payload((1.0, np.array([0.1, 0, 0]), np.eye(3) * 1e-3, "link_6"), "paper")
    q = np.full(6, 0.4)
    np.testing.assert_array_equal(split_torques(good.model, q, q, q).total,
                                  split_torques(bare.with_payload(1.0, payload_model="paper"), q, q, q).total)
    assert Arm.of(bare, ["j1", "j2", "j3", "j4", "j5", "j6"]).names[0] == "j1"
    with pytest.raises(ConfigError, match="joint_names"):
        Arm.of(bare, ["j1"])


# ---- limits -------------------------------------------------------------------------------------
URDF = """<robot name="lim">
  <link name="base"/><link name="l1"><inertial><mass value="1"/><origin xyz="0.1 0 0"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="l2"><inertial><mass value="1"/><origin xyz="0.1 0 0"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="l3"><inertial><mass value="1"/><origin xyz="0.1 0 0"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" velocity="2" effort="10"/></joint>
  <joint name="j2" type="continuous"><parent link="l1"/><child link="l2"/><axis xyz="0 1 0"/>
    <origin xyz="0.2 0 0"/><limit velocity="4" effort="10"/></joint>
  <joint name="j3" type="prismatic"><parent link="l2"/><child link="l3"/><axis xyz="1 0 0"/>
    <origin xyz="0.2 0 0"/><limit lower="0" upper="0.3" velocity="0.5" effort="10"/></joint>
</robot>"""


def test_limits_of_a_urdf_velocity_and_position():
    model = load_model(URDF)
    lim = Limits.of(model, velocity_factor=2.0, position_margin=0.1)
    assert lim.velocity == ((0, 4.0), (1, 8.0), (2, 1.0))
    assert [p[0] for p in lim.position] == [0, 2]                 # j2 is continuous: no position limit
    lim.check([1.1, 100.0, -0.1], [4.0, -8.0, 1.0])               # at the bounds: plausible
    assert reason_of(lim.check, [0.0, 0.0, 0.0], [0.0, 8.0 + 1e-9, 0.0]) is Reason.VELOCITY_LIMIT
    assert reason_of(lim.check, [0.0, 0.0, 0.0], [0.0, 0.0, -1e308]) is Reason.VELOCITY_LIMIT
    assert reason_of(lim.check, [-1.1 - 1e-9, 0.0, 0.0], [0.0] * 3) is Reason.POSITION_LIMIT
    assert reason_of(lim.check, [0.0, 0.0, 0.41], [0.0] * 3) is Reason.POSITION_LIMIT
    assert not Limits.of(model, 0.0, -1.0).active                  # both off


def test_a_model_without_limits_is_not_checked():
    for name in ("puma560", "planar2"):
        assert not Limits.of(load_model(name), 3.0, 0.5).active
    stanford = Limits.of(load_model("stanford"), 3.0, 0.5)        # its prismatic joint has limits
    assert stanford.velocity == () and [p[0] for p in stanford.position] == [2]


def test_a_mimic_joint_has_no_coordinate_of_its_own_to_check():
    """A model's joints include mimic joints (a gripper's second finger), the state only its
    coordinates: only those are checked (an index past the state was an IndexError in the node)."""
    urdf = URDF.replace('</robot>', '''<link name="l4"><inertial><mass value="0.1"/>
    <inertia ixx="0.001" iyy="0.001" izz="0.001" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <joint name="j4" type="prismatic"><parent link="l2"/><child link="l4"/><axis xyz="0 1 0"/>
    <limit lower="0" upper="0.3" velocity="0.5" effort="10"/><mimic joint="j3"/></joint>
</robot>''')
    model = load_model(urdf)
    assert len(model.joints) == model.n + 1
    lim = Limits.of(model, 2.0, 0.1)
    assert max(i for i, _ in lim.velocity) == model.n - 1 and max(p[0] for p in lim.position) == model.n - 1
    lim.check([0.0, 0.0, 0.1], [0.0, 0.0, 0.2])
    assert reason_of(lim.check, [0.0, 0.0, 0.5], [0.0] * 3) is Reason.POSITION_LIMIT
