"""Issue 25: the payload_estimator node through ROS (inside scripts/netns-run): on a synthetic
joint_states stream with effort (the core's torques for a PUMA 560 carrying 2 kg, 0.3 N·m noise)
it publishes a converged payload on ``payload`` (InertiaStamped, latched), and the inverse_dynamics
node, allow-listing it with ``payload_publishers``, carries that payload; a state without effort is
counted and publishes nothing."""
from __future__ import annotations

import time
import uuid

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import InertiaStamped
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState

import payload_streams as ps
from node_support import NodeProcess, init_rclpy, shutdown_rclpy, stamp_origin, unique_ns
from ledyn_ros.dynamics import load_model
from ledyn_ros.experiments.supervisor import command
from ledyn_ros.ros import qos
from ledyn_ros.ros.conversions import float_array, time_msg

MODEL = load_model("puma560")
START = 90.0


class Watcher:
    """Publishes joint_states; collects payload messages and both nodes' diagnostics."""

    def __init__(self, ns: str):
        self.node = rclpy.create_node("payload_test_" + uuid.uuid4().hex[:8])
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.pub = self.node.create_publisher(JointState, f"{ns}/joint_states", qos.JOINT_STATES)
        self.payloads: list = []
        self.diag: dict[str, list] = {"payload_estimator": [], "inverse_dynamics": []}
        self.node.create_subscription(InertiaStamped, f"{ns}/payload", self.payloads.append, qos.PAYLOAD)
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, qos.DIAGNOSTICS)
        self.ns = ns

    def _on_diag(self, msg):
        for s in msg.status:
            for name, got in self.diag.items():
                if s.name.startswith(f"{self.ns}/{name}:"):
                    got.append({kv.key: kv.value for kv in s.values})

    def spin_until(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def last(self, name: str) -> dict:
        return self.diag[name][-1] if self.diag[name] else {}

    def close(self):
        self.executor.remove_node(self.node)
        self.node.destroy_node()


def js(names, t_ns, q, qd, effort) -> JointState:
    m = JointState()
    m.header.stamp = time_msg(int(t_ns))
    m.name = list(names)
    m.position, m.velocity = float_array(q), float_array(qd)
    m.effort = float_array(effort) if effort is not None else float_array([])
    return m


@pytest.fixture()
def cell():
    init_rclpy()
    ns = unique_ns()
    estimator = NodeProcess("-p", "model:=puma560", "-p", "diagnostics_period:=0.2", ns=ns,
                            cmd=command("payload_estimator"))
    node = NodeProcess("-p", "model:=puma560", "-p", "diagnostics_period:=0.2",
                       "-p", 'payload_publishers:=["payload_estimator"]', ns=ns)
    w = Watcher(ns)
    try:
        def up():
            for p in (estimator, node):
                if not p.alive():
                    raise AssertionError(f"exited with {p.proc.returncode}:\n{p.log()}")
            return w.pub.get_subscription_count() >= 2 and w.last("payload_estimator") and w.last("inverse_dynamics")
        assert w.spin_until(up, START), estimator.log() + node.log()
        yield w, estimator, node
    finally:
        w.close()
        estimator.close()
        node.close()
        shutdown_rclpy()


def test_the_node_publishes_a_converged_payload_and_inverse_dynamics_takes_it(cell):
    w, estimator, node = cell
    names = MODEL.joint_names
    t, q, qd, tau, _ = ps.stream(MODEL, [(12.0, 2.0, ps.COM, ps.INERTIA)], noise=0.3, seed=11)
    t = t - t[0] + stamp_origin() + 3500 * 10**9          # near the node's clock (stamp_future_limit)
    # a state without effort first: counted, nothing published
    w.pub.publish(js(names, t[0] - 10**9, q[0], qd[0], None))
    assert w.spin_until(lambda: int(w.last("payload_estimator").get("rejected.empty_effort", 0)) >= 1, 30), \
        w.last("payload_estimator")
    assert w.payloads == []
    wall0 = time.monotonic()
    for k in range(len(t)):                              # at the stream's own rate: best effort drops nothing
        w.pub.publish(js(names, t[k], q[k], qd[k], tau[k]))
        if k % 10 == 9:
            lag = (t[k] - t[0]) * 1e-9 - (time.monotonic() - wall0)
            w.executor.spin_once(timeout_sec=max(lag, 0.0))
        if w.payloads:
            break
    assert w.spin_until(lambda: bool(w.payloads), 30), (w.last("payload_estimator"), estimator.log())
    p = w.payloads[0]
    assert p.header.frame_id == "link_6"
    com = np.array([p.inertia.com.x, p.inertia.com.y, p.inertia.com.z])
    assert abs(p.inertia.m - 2.0) <= 0.04 and np.abs(com - ps.COM).max() <= 0.01, (p.inertia.m, com)
    w.spin_until(lambda: False, 2.0)                      # what the estimator still had queued
    assert 1 <= len(w.payloads) <= 4                      # the estimate, then at most three refinements
    for r in w.payloads:
        c = np.array([r.inertia.com.x, r.inertia.com.y, r.inertia.com.z])
        assert abs(r.inertia.m - 2.0) <= 0.04 and np.abs(c - ps.COM).max() <= 0.01
    p = w.payloads[-1]
    com = np.array([p.inertia.com.x, p.inertia.com.y, p.inertia.com.z])
    assert w.spin_until(lambda: w.last("payload_estimator").get("state") == "holding", 30), \
        w.last("payload_estimator")
    d = w.last("payload_estimator")
    assert d["published_mass_kg"] == repr(p.inertia.m) and float(d["sigma_mass_kg"]) < 0.02
    assert 0.2 < float(d["residual_rms_nm"]) < 0.6            # the stream's 0.3 N·m of noise
    # inverse_dynamics allows the estimator and carries what it published
    assert w.spin_until(lambda: w.last("inverse_dynamics").get("payload_mass_kg") == repr(p.inertia.m), 30), \
        (w.last("inverse_dynamics"), node.log())
    got = w.last("inverse_dynamics")
    assert got["payload_from"].endswith("/payload_estimator") and got["payload_frame"] == "link_6"
    assert np.allclose([float(x) for x in got["payload_com_m"].split()], com, rtol=0, atol=1e-12)
    assert int(got["rejected.unauthorized"]) == 0
    for p_ in (estimator, node):
        rc, _ = p_.stop()
        assert rc == 0, p_.log()


def test_the_model_can_come_from_robot_description_and_bad_start_up_values_stop_it():
    from std_msgs.msg import String
    from ledyn_ros.dynamics.urdf_export import to_urdf
    init_rclpy()
    ns = unique_ns()
    estimator = NodeProcess("-p", "model:=robot_description", "-p", "diagnostics_period:=0.2", ns=ns,
                            cmd=command("payload_estimator"))
    w = Watcher(ns)
    pub = w.node.create_publisher(String, f"{ns}/robot_description", qos.ROBOT_DESCRIPTION)
    try:
        assert w.spin_until(lambda: w.last("payload_estimator").get("state") == "(no model)", START), estimator.log()
        pub.publish(String(data=to_urdf(MODEL)))
        assert w.spin_until(lambda: w.last("payload_estimator").get("model") == "puma560", START), estimator.log()
        d = w.last("payload_estimator")
        # the URDF export's hand frame, where the YAML model's link_6 frame is
        assert d["model_from"] == "robot_description topic" and d["frame"] == "link_6_frame"
        assert d["state"] == "converging"
        rc, _ = estimator.stop()
        assert rc == 0, estimator.log()
    finally:
        w.close()
        estimator.close()
        shutdown_rclpy()
    for bad, word in ((["-p", "window:=20"], "window"), (["-p", "frame:=world"], "parameter 'frame'"),
                      (["-p", "model:=no_such_arm"], "model")):
        p = NodeProcess(*bad, ns=unique_ns(), cmd=command("payload_estimator"))
        try:
            assert p.proc.wait(timeout=START) == 2 and word in p.log(), p.log()
        finally:
            p.close()


def test_a_models_friction_is_given_to_the_estimator_as_it_takes_it():
    """RobotModel.friction_torque as the estimator's (q, q̇, q̈) -> torques; none without friction
    (the live loop's estimator crashed on the model's one-argument method)."""
    from test_urdf_friction import URDF

    from ledyn_ros.ros.payload_estimator_node import friction_of
    m = load_model(URDF.format(d1='<dynamics damping="0.5" friction="1.25"/>', d2='<dynamics damping="0.1"/>'))
    fn = friction_of(m)
    qd = np.array([[0.2, -0.4], [-1.0, 0.0]])
    assert np.array_equal(fn(np.zeros_like(qd), qd, np.zeros_like(qd)), m.friction_torque(qd))
    assert friction_of(load_model(URDF.format(d1="", d2=""))) is None and friction_of(load_model("puma560")) is None
