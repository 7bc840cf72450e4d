"""The node's own CDR (ledyn_ros/ros/cdr.py) against two independent implementations: rclpy's
(rmw_fastrtps typesupport) and rosbags'. Every byte written must equal theirs; everything they
write must be read back the same; bytes that are no JointState must be rejected, never crash."""
import math
import struct

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ledyn_ros.ros.cdr import CommandWriter, EffortStateWriter, JointStateReader
from ledyn_ros.ros.conversions import Reason, Rejected, command_msg, effort_msg, float_array, stamp_ns, time_msg

STORE = get_typestore(Stores.ROS2_JAZZY)
NAME_SETS = [
    ["joint_1", "joint_2", "joint_3", "joint_4", "joint_5", "joint_6"],
    ["a"], ["ab", "abc", "abcd", "abcde"],                     # every string length mod 4
    ["shoulder_pan_joint", "ellbogen_gelenk_ü", "j"],          # non-ASCII: UTF-8 byte length counts
    [f"arm_{i}_joint" for i in range(12)],
]


def rosbags_cdr(msg_obj, type_name: str) -> bytes:
    return bytes(STORE.serialize_cdr(msg_obj, type_name))


def rosbags_joint_state(sec, nanosec, frame_id, names, position, velocity, effort):
    Header = STORE.types["std_msgs/msg/Header"]
    Time = STORE.types["builtin_interfaces/msg/Time"]
    JS = STORE.types["sensor_msgs/msg/JointState"]
    f = lambda v: np.asarray(v, dtype=np.float64)   # noqa: E731
    return JS(header=Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame_id), name=list(names),
              position=f(position), velocity=f(velocity), effort=f(effort))


@pytest.mark.parametrize("names", NAME_SETS)
@pytest.mark.parametrize("frame_id", ["", "x", "base_link"])
def test_effort_state_bytes_equal_rosbags_and_read_back_by_rclpy(names, frame_id, rng):
    w = EffortStateWriter(names, frame_id=frame_id)
    for _ in range(5):
        values = rng.normal(scale=100.0, size=len(names)).tolist()
        sec, nanosec = int(rng.integers(0, 2**31 - 1)), int(rng.integers(0, 10**9))
        data = w.render(sec, nanosec, values)
        assert data == rosbags_cdr(rosbags_joint_state(sec, nanosec, frame_id, names, [], [], values),
                                   "sensor_msgs/msg/JointState")
        m = deserialize_message(data, JointState)
        assert (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id) == (sec, nanosec, frame_id)
        assert list(m.name) == names and len(m.position) == 0 and len(m.velocity) == 0
        assert list(m.effort) == values                    # bit for bit


def test_effort_state_special_values_survive_bit_for_bit():
    names = NAME_SETS[0]
    values = [1.5, -2.25, math.inf, -0.0, 1e-300, 7.0]      # no check here: the node checks before
    data = EffortStateWriter(names).render(12, 345, values)
    got = np.asarray(deserialize_message(data, JointState).effort)
    assert got.tobytes() == np.array(values).tobytes()
    # rclpy's own bytes hold the same message (its padding bytes are not initialised, so the
    # comparison is field by field, and byte for byte with rosbags above)
    own = deserialize_message(bytes(serialize_message(effort_msg(time_msg(12_000_000_345), names, values))),
                              JointState)
    assert np.asarray(own.effort).tobytes() == got.tobytes() and list(own.name) == names


@pytest.mark.parametrize("n", [1, 2, 6, 7])
def test_command_bytes_equal_rosbags_of_rclpys_message(n, rng):
    w = CommandWriter(n)
    values = rng.normal(size=n).tolist()
    data = w.render(values)
    assert data == rosbags_cdr(STORE.deserialize_cdr(bytes(serialize_message(command_msg(values))),
                                                     "std_msgs/msg/Float64MultiArray"),
                               "std_msgs/msg/Float64MultiArray")
    m = deserialize_message(data, Float64MultiArray)
    assert list(m.data) == values
    d = m.layout.dim
    assert len(d) == 1 and (d[0].label, d[0].size, d[0].stride, m.layout.data_offset) == ("joints", n, n, 0)
    ros = STORE.deserialize_cdr(data, "std_msgs/msg/Float64MultiArray")
    assert ros.data.tolist() == values


def test_writers_reuse_their_buffer_but_return_independent_bytes():
    w = EffortStateWriter(["a", "b"])
    first = w.render(1, 2, [1.0, 2.0])
    second = w.render(3, 4, [5.0, 6.0])
    assert first != second
    assert list(deserialize_message(first, JointState).effort) == [1.0, 2.0]


def random_joint_state(rng, names=None):
    names = names if names is not None else NAME_SETS[int(rng.integers(len(NAME_SETS)))]
    n = len(names)
    lengths = [int(rng.choice([0, n, n, max(0, n - 1), n + 2])) for _ in range(3)]
    frame = "".join(rng.choice(list("abcxyz_"), size=int(rng.integers(0, 9))))
    m = JointState()
    m.header.stamp.sec = int(rng.integers(0, 2**31 - 1))
    m.header.stamp.nanosec = int(rng.integers(0, 10**9))
    m.header.frame_id = frame
    m.name = list(names)
    m.position, m.velocity, m.effort = (float_array(rng.normal(size=k)) for k in lengths)
    return m


def assert_view_is(view, m):
    assert (view.sec, view.nanosec) == (m.header.stamp.sec, m.header.stamp.nanosec)
    assert view.stamp_ns == stamp_ns(m.header.stamp)
    assert view.name == tuple(m.name)
    for field in ("position", "velocity", "effort"):
        got = getattr(view, field)
        assert got.dtype == np.float64 and np.array_equal(got, np.asarray(getattr(m, field)))


def test_reader_reads_what_rclpy_writes_and_knows_its_true_size(rng):
    reader = JointStateReader()
    for _ in range(300):
        m = random_joint_state(rng)
        raw = bytes(serialize_message(m))                   # rclpy: may end in junk bytes
        view = reader.read(raw)
        assert_view_is(view, m)
        exact = rosbags_cdr(rosbags_joint_state(m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id,
                                                m.name, m.position, m.velocity, m.effort),
                            "sensor_msgs/msg/JointState")
        assert view.size == len(exact)
        STORE.deserialize_cdr(raw[:view.size], "sensor_msgs/msg/JointState")   # rosbags: exact size or raises
        assert_view_is(reader.read(exact), m)                                  # and rosbags' own bytes


def test_reader_name_cache_follows_changes(rng):
    reader = JointStateReader()
    a = NAME_SETS[0]
    b = list(reversed(a))
    c = a[:5] + ["joint_7"]                                   # same length, last name differs
    for names in (a, a, b, a, c, c, a):
        m = random_joint_state(rng, names)
        assert reader.read(bytes(serialize_message(m))).name == tuple(names)
    # the same name block at another offset (a longer frame_id) is parsed again, correctly
    m = random_joint_state(rng, a)
    m.header.frame_id = "a_much_longer_frame_id"
    assert reader.read(bytes(serialize_message(m))).name == tuple(a)


def test_reader_arrays_are_read_only_views():
    m = random_joint_state(np.random.default_rng(1), NAME_SETS[0])
    m.position = float_array(np.arange(6.0))
    view = JointStateReader().read(bytes(serialize_message(m)))
    with pytest.raises(ValueError):
        view.position[0] = 1.0


def exact_bytes(m) -> bytes:
    raw = bytes(serialize_message(m))
    return raw[:JointStateReader().read(raw).size]


def test_every_truncation_is_rejected_as_malformed(rng):
    for names in NAME_SETS[:3]:
        data = exact_bytes(random_joint_state(rng, names))
        for k in range(len(data)):
            with pytest.raises(Rejected) as info:
                JointStateReader().read(data[:k])
            assert info.value.reason is Reason.MALFORMED, k


def test_corrupted_bytes_never_raise_anything_but_rejected(rng):
    base = exact_bytes(random_joint_state(rng, NAME_SETS[0]))
    reader = JointStateReader()
    outcomes = {"read": 0, "rejected": 0}
    for _ in range(3000):
        data = bytearray(base)
        for _ in range(int(rng.integers(1, 4))):
            data[int(rng.integers(4, len(data)))] = int(rng.integers(256))
        try:
            view = reader.read(bytes(data))
        except Rejected as exc:
            assert exc.reason is Reason.MALFORMED and "JointState" in exc.detail
            outcomes["rejected"] += 1
            continue
        outcomes["read"] += 1
        assert view.size <= len(data)
        assert all(isinstance(nm, str) for nm in view.name)
    assert outcomes["read"] and outcomes["rejected"]     # both happen: flips in doubles read fine


def test_huge_counts_are_rejected_without_allocating():
    data = bytearray(exact_bytes(random_joint_state(np.random.default_rng(2), NAME_SETS[1])))
    name_count_at = 16 + struct.unpack_from("<I", data, 12)[0]
    name_count_at += -(name_count_at - 4) % 4
    data[name_count_at:name_count_at + 4] = struct.pack("<I", 2**32 - 1)
    with pytest.raises(Rejected, match="name count"):
        JointStateReader().read(bytes(data))


def test_other_encapsulations():
    with pytest.raises(Rejected, match="encapsulation 0003"):
        JointStateReader().read(b"\x00\x03\x00\x00" + b"\x00" * 40)
    with pytest.raises(Rejected, match="encapsulation none"):
        JointStateReader().read(b"")
    # big-endian CDR is valid (a big-endian host writes it): read through rclpy
    be = (b"\x00\x00\x00\x00" + struct.pack(">iI", 5, 6) + struct.pack(">I", 1) + b"\x00" + b"\x00" * 3
          + struct.pack(">I", 1) + struct.pack(">I", 2) + b"a\x00" + b"\x00" * 2
          + struct.pack(">I", 1) + struct.pack(">d", 0.5)
          + struct.pack(">I", 1) + b"\x00" * 4 + struct.pack(">d", -1.5) + struct.pack(">I", 0))
    view = JointStateReader().read(be)
    assert view.name == ("a",) and view.position.tolist() == [0.5] and view.velocity.tolist() == [-1.5]
    assert (view.sec, view.nanosec) == (5, 6) and view.effort.size == 0
    with pytest.raises(Rejected) as info:
        JointStateReader().read(be[:30])
    assert info.value.reason is Reason.MALFORMED
