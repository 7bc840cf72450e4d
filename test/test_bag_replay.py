"""``replay BAG`` as its own process: the recorded inputs come back on their topics, in order,
byte-equal in content, with their recorded QoS; outputs are not replayed."""
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from geometry_msgs.msg import InertiaStamped
from sensor_msgs.msg import JointState

from ledyn_ros.dynamics import load_model, split_torques
from ledyn_ros.ros import replay
from ledyn_ros.ros.recording import BagRecorder
from synthetic_run import record_split_run


def make_bag(tmp_path, n=60):
    model = load_model("planar2")
    rng = np.random.default_rng(7)
    q, qd, qdd = rng.uniform(-1, 1, (3, n, model.n))
    s = split_torques(model, q, qd, qdd)
    rec = BagRecorder(str(tmp_path), prefix="replay")
    loads = np.where(np.arange(n) < n // 2, 0.0, 0.5)
    stamps = 2_000_000_000 + np.arange(n) * 2_000_000
    record_split_run(rec, model.joint_names, stamps, q, qd, qdd, s, loads=loads, state_source="joint_states")
    assert rec.close()
    return rec.path, q, qd, stamps


@pytest.mark.timeout(120)
def test_replay_plays_the_inputs_back(tmp_path):
    bag, q, qd, stamps = make_bag(tmp_path)
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("replay_test", context=ctx)
    got_js, got_payload, got_out = [], [], []
    sensor = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
    latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(JointState, "joint_states", got_js.append, sensor)
    node.create_subscription(InertiaStamped, "payload", got_payload.append, latched)
    node.create_subscription(JointState, "/inverse_dynamics/total", got_out.append, sensor)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)
    th = threading.Thread(target=spin, daemon=True)
    th.start()
    try:
        p = subprocess.run([sys.executable, "-m", "ledyn_ros.ros.replay", str(bag), "--rate", "2",
                            "--wait-for-subscribers", "20"], capture_output=True, text=True, timeout=90)
        assert p.returncode == 0, p.stderr
        assert "joint_states: 60" in p.stdout and "payload: 2" in p.stdout
        deadline = time.monotonic() + 20
        while (len(got_js) < 60 or len(got_payload) < 2) and time.monotonic() < deadline:
            time.sleep(0.02)
    finally:
        stop.set()
        th.join(5)
        node.destroy_node()
        rclpy.shutdown(context=ctx)
    assert len(got_js) == 60
    for i, m in enumerate(got_js):
        assert m.header.stamp.sec * 10**9 + m.header.stamp.nanosec == stamps[i]
        np.testing.assert_array_equal(np.asarray(m.position), q[i])
        np.testing.assert_array_equal(np.asarray(m.velocity), qd[i])
    assert [m.inertia.m for m in got_payload] == [0.0, 0.5]
    assert got_out == []                                  # outputs are not inputs: not replayed


def test_qos_comes_from_the_recorded_metadata():
    from ledyn_ros.ros import qos as node_qos
    from ledyn_ros.ros.recording import offered_qos_yaml
    p = replay.qos_from_metadata(offered_qos_yaml(node_qos.PAYLOAD))
    assert p.durability == DurabilityPolicy.TRANSIENT_LOCAL and p.reliability == ReliabilityPolicy.RELIABLE
    p = replay.qos_from_metadata(offered_qos_yaml(node_qos.JOINT_STATES))
    assert p.reliability == ReliabilityPolicy.BEST_EFFORT
    names = "- history: keep_last\n  depth: 3\n  reliability: best_effort\n  durability: volatile\n"
    assert replay.qos_from_metadata(names).reliability == ReliabilityPolicy.BEST_EFFORT
    assert replay.qos_from_metadata("").reliability == ReliabilityPolicy.RELIABLE
    assert replay.qos_from_metadata(": not yaml [").reliability == ReliabilityPolicy.RELIABLE


def test_replay_of_a_non_bag_says_so(tmp_path):
    junk = tmp_path / "x.mcap"
    junk.write_text("nope")
    p = subprocess.run([sys.executable, "-m", "ledyn_ros.ros.replay", str(junk)], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 1 and "not an MCAP file" in p.stderr
