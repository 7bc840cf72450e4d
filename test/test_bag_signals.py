"""The ``recorder`` executable as its own process: SIGINT/SIGTERM close a complete bag with nothing
lost; after SIGKILL every message in a closed chunk reads back and the loss is bounded by the
chunk time; a full disk is an error while the process keeps running. Real rclpy, Fast DDS,
loopback only (the suite runs inside scripts/netns-run)."""
import shutil
import signal
import subprocess
import sys
import time

import pytest
import rclpy
from rclpy.duration import Duration
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from ledyn_ros.bags.reader import BagStream

RELIABLE_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1000, reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture
def node():
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    n = rclpy.create_node("bag_signal_test", context=ctx)
    yield n
    n.destroy_node()
    rclpy.shutdown(context=ctx)


def start_recorder(bag_dir, *topics, chunk_seconds=0.2, wrap=None, as_parameter=False):
    given = (["--ros-args", "-p", f"topics:=[{','.join(topics)}]"] if as_parameter else list(topics))
    cmd = [sys.executable, "-m", "ledyn_ros.ros.recorder_node", "--bag-dir", str(bag_dir),
           "--chunk-seconds", str(chunk_seconds), *given]
    if wrap:
        cmd = wrap(cmd)
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def wait_matched(pub, proc, timeout=30.0):
    deadline = time.monotonic() + timeout
    while pub.get_subscription_count() < 1:
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, "the recorder never subscribed"
        time.sleep(0.02)


def js(i: int) -> JointState:
    m = JointState(name=["a", "b"], position=[float(i), -float(i)], velocity=[0.5, 0.25])
    m.header.stamp.sec, m.header.stamp.nanosec = 100 + i // 1000, (i % 1000) * 1_000_000
    return m


def the_bag(bag_dir):
    bags = [p for p in bag_dir.iterdir() if p.is_dir()]
    assert len(bags) == 1, bags
    return bags[0]


@pytest.mark.timeout(120)
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_stop_signal_closes_a_complete_bag_with_nothing_lost(tmp_path, node, sig):
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    pub = node.create_publisher(JointState, "joint_states", RELIABLE_ALL)
    # SIGINT: topics on the command line; SIGTERM: topics as the ROS parameter
    proc = start_recorder(tmp_path, "joint_states", as_parameter=(sig == signal.SIGTERM))
    try:
        wait_matched(pub, proc)
        n = 400
        for i in range(n):
            pub.publish(js(i))
        assert pub.wait_for_all_acked(Duration(seconds=20))
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "/joint_states: 400" in out
    bag = the_bag(tmp_path)
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:                          # metadata.yaml + summary: a complete bag
        assert reader.message_count == n
        positions = [store.deserialize_cdr(raw, c.msgtype).position[0] for c, _, raw in reader.messages()]
    assert positions == [float(i) for i in range(n)]
    s = BagStream(bag)
    assert sum(1 for _ in s.messages()) == n and s.report.complete


@pytest.mark.timeout(120)
def test_sigkill_loses_only_the_open_chunk(tmp_path, node):
    chunk_seconds = 0.2
    pub = node.create_publisher(JointState, "joint_states", RELIABLE_ALL)
    proc = start_recorder(tmp_path, "joint_states", chunk_seconds=chunk_seconds)
    try:
        wait_matched(pub, proc)
        # phase A: 300 messages, then no traffic: the time limit must close their chunk(s)
        n_a = 300
        for i in range(n_a):
            pub.publish(js(i))
        assert pub.wait_for_all_acked(Duration(seconds=20))
        bag = the_bag(tmp_path)
        deadline, readable = time.monotonic() + 20.0, 0
        while readable < n_a and time.monotonic() < deadline:
            readable = sum(1 for _ in BagStream(bag).messages())
            time.sleep(0.05)
        assert readable == n_a, "chunks were not closed by time"
        # phase B: a steady stream, killed in the middle
        sent_at = []
        t_end = time.monotonic() + 1.0
        i = n_a
        while time.monotonic() < t_end:
            pub.publish(js(i))
            sent_at.append(time.monotonic())
            i += 1
            time.sleep(0.004)
        killed_at = time.monotonic()
        proc.send_signal(signal.SIGKILL)
        proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    total = i
    s = BagStream(bag)
    got = [s.decode(m).position[0] for m in s.messages()]
    assert not s.report.complete                          # no summary after a kill
    assert got == [float(k) for k in range(len(got))]     # a prefix, in order, nothing garbled
    assert n_a <= len(got) <= total
    lost_sent_at = sent_at[len(got) - n_a:]
    # everything published more than ~a second before the kill survived (chunk_seconds = 0.2)
    assert all(killed_at - t < 1.0 for t in lost_sent_at), (len(got), total)


@pytest.mark.timeout(120)
@pytest.mark.needs_netns      # a tiny tmpfs in a mount namespace of its own (unshare -m)
def test_disk_full_recorder_keeps_running_and_says_why(tmp_path, node):
    if shutil.which("unshare") is None:
        pytest.fail("unshare (util-linux) is needed for the tiny-tmpfs disk-full test")
    mnt = tmp_path / "tiny"
    mnt.mkdir()

    def wrap(cmd):
        inner = " ".join(f"'{c}'" for c in cmd)
        return ["unshare", "-m", "sh", "-c", f"mount -t tmpfs -o size=32k ledyn_tiny {mnt} && exec {inner}"]

    import random
    pub = node.create_publisher(JointState, "joint_states", RELIABLE_ALL)
    proc = start_recorder(mnt / "bags", "joint_states", chunk_seconds=0.05, wrap=wrap)
    try:
        wait_matched(pub, proc)
        for i in range(300):
            m = JointState(name=[f"j{k}" for k in range(32)], position=[random.random() for _ in range(32)])
            pub.publish(m)
        assert pub.wait_for_all_acked(Duration(seconds=20))
        assert proc.poll() is None, "the recorder died on a full disk"
        # still alive and still taking messages
        for i in range(10):
            pub.publish(js(i))
        assert pub.wait_for_all_acked(Duration(seconds=20))
        assert proc.poll() is None
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1
    assert "No space left on device" in err + out
    assert "Traceback" not in err
