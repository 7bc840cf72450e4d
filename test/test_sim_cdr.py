"""The sim arm's and the reference's CDR writers (ledyn_ros/ros/cdr.py, issue 27) against rosbags'
serialiser and rclpy's reader: every byte equal to rosbags', every value read back by rclpy bit for
bit; ``read_clock`` reads what rclpy writes, both byte orders, and refuses what is no Clock."""
import math
import struct

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

from ledyn_ros.ros.cdr import ClockWriter, JointStateWriter, ReferenceWriter, read_clock
from ledyn_ros.ros.conversions import reference_msg, state_msg, time_msg

STORE = get_typestore(Stores.ROS2_JAZZY)
NAME_SETS = [
    ["joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6"],
    ["a"], ["ab", "abc", "abcd", "abcde"],                     # every string length mod 4
    ["shoulder_pan_joint", "ellbogen_gelenk_ü", "j"],          # non-ASCII: UTF-8 byte length counts
    [f"arm_{i}_joint" for i in range(7)],
]
T = STORE.types


def _rosbags(obj, type_name):
    return bytes(STORE.serialize_cdr(obj, type_name))


def _f(v):
    return np.asarray(v, dtype=np.float64)


@pytest.fixture
def rng():
    return np.random.default_rng(27)


@pytest.mark.parametrize("names", NAME_SETS)
@pytest.mark.parametrize("frame_id", ["", "world"])
def test_joint_state_bytes_equal_rosbags_and_read_back_by_rclpy(names, frame_id, rng):
    w = JointStateWriter(names, frame_id=frame_id)
    n = len(names)
    for _ in range(4):
        q, qd, tau = (rng.normal(scale=s, size=n).tolist() for s in (1.0, 3.0, 100.0))
        sec, nanosec = int(rng.integers(0, 2**31 - 1)), int(rng.integers(0, 10**9))
        data = w.render(sec, nanosec, q, qd, tau)
        want = T["sensor_msgs/msg/JointState"](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                            frame_id=frame_id),
            name=list(names), position=_f(q), velocity=_f(qd), effort=_f(tau))
        assert data == _rosbags(want, "sensor_msgs/msg/JointState")
        m = deserialize_message(data, JointState)
        assert (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) == (sec, nanosec, frame_id)
        assert list(m.name) == names
        assert (list(m.position), list(m.velocity), list(m.effort)) == (q, qd, tau)     # bit for bit


def test_joint_state_equals_the_message_the_sim_built_before():
    names = NAME_SETS[0]
    q, qd, tau = [0.1, -0.2, math.pi, -0.0, 1e-300, 7.0], [1.0] * 6, [-3.5, 2.0, 0.0, 1.0, 2.0, 3.0]
    ns = 1_766_400_000_123_456_789
    data = JointStateWriter(names).render(*divmod(ns, 10**9), q, qd, tau)
    own = deserialize_message(bytes(serialize_message(state_msg(time_msg(ns), names, q, qd, tau))), JointState)
    got = deserialize_message(data, JointState)
    assert got.header == own.header and list(got.name) == list(own.name)
    for field in ("position", "velocity", "effort"):
        assert np.asarray(getattr(got, field)).tobytes() == np.asarray(getattr(own, field)).tobytes()


def test_joint_state_wrong_length_raises():
    w = JointStateWriter(NAME_SETS[0])
    for bad in ([1.0] * 5, [1.0] * 7):
        with pytest.raises(ValueError):
            w.render(0, 0, bad, [0.0] * 6, [0.0] * 6)
        with pytest.raises(ValueError):
            ReferenceWriter(NAME_SETS[0]).render(0, 0, [0.0] * 6, [0.0] * 6, bad)


@pytest.mark.parametrize("names", NAME_SETS)
def test_reference_bytes_equal_rosbags_of_rclpys_message(names, rng):
    w = ReferenceWriter(names)
    n = len(names)
    for _ in range(4):
        q, qd, qdd = (rng.normal(size=n).tolist() for _ in range(3))
        ns = int(rng.integers(0, 2**31 * 10**9))
        data = w.render(*divmod(ns, 10**9), q, qd, qdd)
        sec, nanosec = divmod(ns, 10**9)
        want = T["trajectory_msgs/msg/JointTrajectory"](
            header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec),
                                            frame_id=""),
            joint_names=list(names),
            points=[T["trajectory_msgs/msg/JointTrajectoryPoint"](
                positions=_f(q), velocities=_f(qd), accelerations=_f(qdd), effort=_f([]),
                time_from_start=T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0))])
        assert data == _rosbags(want, "trajectory_msgs/msg/JointTrajectory")
        # rclpy's own bytes of conversions.reference_msg hold the same message (its padding is not
        # initialised, and it pads the end: compared field by field)
        own = deserialize_message(bytes(serialize_message(reference_msg(names, q, qd, qdd, ns))), JointTrajectory)
        m = deserialize_message(data, JointTrajectory)
        assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == ns and list(m.joint_names) == names
        (pt,) = m.points
        assert (list(pt.positions), list(pt.velocities), list(pt.accelerations)) == (q, qd, qdd)
        assert len(pt.effort) == 0 and (pt.time_from_start.sec, pt.time_from_start.nanosec) == (0, 0)
        assert m == own


def test_clock_bytes_equal_rclpys_and_read_back():
    w = ClockWriter()
    for ns in (0, 1, 999_999_999, 1_000_000_000, 1_766_400_000_123_456_789, (2**31 - 1) * 10**9):
        sec, nanosec = divmod(ns, 10**9)
        data = w.render(sec, nanosec)
        assert data == bytes(serialize_message(Clock(clock=time_msg(ns))))
        assert read_clock(data) == ns
        assert read_clock(bytes(serialize_message(Clock(clock=time_msg(ns))))) == ns
        big = b"\x00\x00\x00\x00" + struct.pack(">iI", sec, nanosec)
        assert read_clock(big) == ns


@pytest.mark.parametrize("bad", [b"", b"\x00\x01\x00\x00", b"\x00\x01\x00\x00\x01\x02\x03", b"\x01\x01\x00\x00" + bytes(8),
                                 b"\x00\x07\x00\x00" + bytes(8)])
def test_read_clock_refuses_what_is_no_clock(bad):
    with pytest.raises(ValueError, match="no rosgraph_msgs/Clock"):
        read_clock(bad)
