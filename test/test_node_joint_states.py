"""joint_states as robots publish them, over real rclpy (issue 28): a UR5 fed by two publishers
(shoulder and elbow with velocities, the wrist positions only) under one stamp, one answer per
state, near the exact split at 200 Hz; a Talos chain cut from the tree (root_link/tip_link) whose
left arm arrives from publishers of its own (positions only) and moves the gravity the node
computes, against the core with those positions held; the joint_states subscription only while
it is used.
"""
import textwrap
import time
import warnings

import numpy as np
import pytest
from sensor_msgs.msg import JointState

from ledyn_ros.ros import qos
from ledyn_ros.dynamics import load_model, split_torques
from ledyn_ros.dynamics.errors import ModelWarning
from node_support import Client, NodeProcess, Stamps, init_rclpy, shutdown_rclpy, unique_ns
from urdf_reference import description

pytestmark = pytest.mark.timeout(300)
NO_JIT = {"LEDYN_JIT": "off"}          # the wiring on the Python kernels (test_jit: the same floats)
MS = 1_000_000


def quiet_load(text, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ModelWarning)
        return load_model(text, **kw)


@pytest.fixture(scope="module")
def ros():
    init_rclpy()
    yield
    shutdown_rclpy()


def start(tmp_path, text, extra=""):
    ns = unique_ns()
    params = tmp_path / "params.yaml"
    params.write_text(f"{ns}/inverse_dynamics:\n  ros__parameters:\n    model: robot_description\n"
                      f"    diagnostics_period: 0.2\n{extra}    robot_description: |\n"
                      + textwrap.indent(text, " " * 6) + "\n")
    proc = NodeProcess("--params-file", str(params), ns=ns, env=NO_JIT)
    client = Client(ns)
    second = client.node.create_publisher(JointState, f"{ns}/joint_states", qos.JOINT_STATES)
    return proc, client, second


def test_ur5_from_two_publishers_one_positions_only(ros, tmp_path):
    text = description("ur_description/urdf/ur5_robot.urdf")
    m = quiet_load(text)
    names = m.joint_names
    proc, client, wrist_pub = start(tmp_path, text)
    stamps = Stamps(time.time_ns())
    try:
        client.wait_connected(proc)
        client.warm_up(lambda t: client.publish_js(names, np.zeros(6), np.zeros(6), t), stamps)
        before = client.wait_diag(lambda v: True)
        # a smooth motion at 200 Hz: joints 1-3 with velocities, 4-6 positions only, one stamp
        rng = np.random.default_rng(28)
        a, w, ph = rng.uniform(0.2, 0.5, 6), rng.uniform(1.0, 2.5, 6), rng.uniform(0, 6, 6)
        t0, k_all = stamps.fresh(), 80
        ts = [t0 + 5 * MS * k for k in range(k_all)]
        stamps.t = ts[-1]
        exact = {}
        for k, t in enumerate(ts):
            s = k * 0.005
            q, qd, qdd = a * np.sin(w * s + ph), a * w * np.cos(w * s + ph), -a * w * w * np.sin(w * s + ph)
            exact[t] = split_torques(m, q, qd, qdd).total
            client.publish_js(names[:3], q[:3], qd[:3], t)
            wrist_pub.publish(client.js_msg(names[3:], q[3:], [], t))
            client.spin_for(0.004)
        client.spin_until(lambda: client.answered(ts[-1]) or False, 10)
        client.spin_for(0.5)
        got = {}
        for msg in client.got["total"]:
            t = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            if t in exact:
                got.setdefault(t, []).append(np.asarray(msg.effort))
        assert all(len(v) == 1 for v in got.values()), "one answer per state"
        assert ts[0] not in got                        # the wrist's first positions: no q̇ yet
        assert len(got) >= 0.9 * (k_all - 1), len(got)   # best effort on loopback: next to none lost
        rel = [np.linalg.norm(v[0] - exact[t]) / np.linalg.norm(exact[t]) for t, v in got.items() if t >= ts[5]]
        assert np.median(rel) < 0.03, np.median(rel)
        after = client.wait_diag(lambda v: int(v["computed_total"]) >= int(before["computed_total"]) + len(got))
        assert int(after["velocity_estimated"]) - int(before["velocity_estimated"]) == len(got)
        assert int(after["rejected_total"]) == int(before["rejected_total"])
        assert "q̇ estimated from positions" in proc.log()
        # the subscription follows state_source: none while the reference drives the node
        assert client.node.count_subscribers(f"{client.ns}/joint_states") == 1
        assert client.set_parameters(state_source="reference")[0].successful
        assert client.spin_until(lambda: client.node.count_subscribers(f"{client.ns}/joint_states") == 0, 10)
        assert client.set_parameters(state_source="joint_states")[0].successful
        assert client.spin_until(lambda: client.node.count_subscribers(f"{client.ns}/joint_states") == 1, 10)
        t = stamps.fresh()
        client.publish_js(names, np.zeros(6), np.zeros(6), t)
        client.wait_outputs(t)
        assert proc.alive()
    finally:
        client.close()
        proc.close()


def test_talos_chain_held_left_arm_from_its_own_publishers_moves_the_gravity(ros, tmp_path):
    text = description("talos_data/robots/talos_reduced.urdf")
    tip = "arm_right_7_link"
    m = quiet_load(text, root="base_link", tip=tip)
    tree = quiet_load(text)
    arm = m.joint_names
    left = [n for n in tree.joint_names if n.startswith("arm_left")]
    head = [n for n in tree.joint_names if n.startswith("head")]
    proc, client, left_pub = start(tmp_path, text, f"    root_link: base_link\n    tip_link: {tip}\n")
    stamps = Stamps(time.time_ns())
    try:
        client.wait_connected(proc)
        client.warm_up(lambda t: client.publish_js(arm, np.zeros(m.n), np.zeros(m.n), t), stamps)
        rng = np.random.default_rng(5)
        q = rng.uniform(-0.5, 0.5, m.n)
        gravities = []
        for lift in (0.0, 1.2):                      # the left arm raised: its weight moves on torso_2
            t_held = stamps.fresh()
            left_pub.publish(client.js_msg(left, np.full(len(left), lift), [], t_held))   # positions only
            left_pub.publish(client.js_msg(head, [0.3, -0.2], [], t_held))
            client.spin_for(0.3)                     # two publishers: the held parts first
            t = stamps.next(MS)
            client.publish_js(arm, q, np.zeros(m.n), t)
            out = client.wait_outputs(t)
            got = np.asarray(out["gravity"].effort)
            held = dict({n: lift for n in left}, **dict(zip(head, (0.3, -0.2))))
            ref = split_torques(quiet_load(text, root="base_link", tip=tip, locked=held), q,
                                np.zeros(m.n), np.zeros(m.n)).gravity
            np.testing.assert_allclose(got, ref, rtol=1e-9, atol=1e-9)
            gravities.append(got)
        assert abs(gravities[1][1] - gravities[0][1]) > 1.0     # torso_2_joint, N·m
        assert proc.alive()
    finally:
        client.close()
        proc.close()
