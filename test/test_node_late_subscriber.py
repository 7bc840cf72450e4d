"""Outputs nobody subscribes to: the node skips publishing and rendering them (and, with none of the
five after ``~/total`` read, the split itself), yet a subscriber that arrives later gets every
sample from then on, and the node's own bag has them all along.

The node asks ``get_subscription_count()`` per output and sample (``_compute``); this tests the
behaviour only: a client subscribed to ``~/total`` alone at first, then to the five other outputs.
"""
import signal
import time
import uuid

import numpy as np
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rosbags.highlevel import AnyReader
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ledyn_ros.bags.stamps import stamp_ns
from ledyn_ros.dynamics import load_model
from ledyn_ros.ros import qos
from node_support import (ANSWER_TIMEOUT, JS_OUTPUTS, OUTPUTS, START_TIMEOUT, NodeProcess, Stamps,
                          check_outputs, expected, init_rclpy, shutdown_rclpy, stamp_origin, unique_ns)

pytestmark = pytest.mark.timeout(300)

MODEL = load_model("puma560")
NAMES = MODEL.joint_names
LATE = tuple(o for o in OUTPUTS if o != "total")


@pytest.fixture()
def ros():
    init_rclpy()
    yield
    shutdown_rclpy()


class TotalFirst:
    """A client that subscribes to ``~/total`` only, and to the other outputs when ``subscribe_late``."""

    def __init__(self, ns: str):
        self.prefix = f"{ns}/inverse_dynamics"
        self.node = rclpy.create_node("late_client_" + uuid.uuid4().hex[:8])
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.pub = self.node.create_publisher(JointState, f"{ns}/joint_states", qos.JOINT_STATES)
        self.got = {name: [] for name in OUTPUTS}
        self.subs = {"total": self._subscribe("total")}

    def _subscribe(self, name):
        msg_type = Float64MultiArray if name == "effort_command" else JointState
        return self.node.create_subscription(msg_type, f"{self.prefix}/{name}",
                                             lambda m, k=name: self.got[k].append(m), qos.OUTPUT)

    def subscribe_late(self):
        for name in LATE:
            self.subs[name] = self._subscribe(name)

    def spin_until(self, cond, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                return False
            self.executor.spin_once(timeout_sec=0.02)
        return True

    def stamps_of(self, name) -> list:
        return [stamp_ns(m.header.stamp) for m in self.got[name]]

    def publish(self, q, qd, t):
        msg = JointState(name=NAMES, position=list(q), velocity=list(qd))
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, 1_000_000_000)
        self.pub.publish(msg)

    def close(self):
        self.executor.remove_node(self.node)
        self.node.destroy_node()


def test_outputs_subscribed_late_get_every_sample_from_then_on(ros, tmp_path, rng):
    ns = unique_ns()
    bag_dir = tmp_path / "bags"
    proc = NodeProcess("-p", "record:=true", "-p", f"bag_dir:={bag_dir}", ns=ns)
    client = TotalFirst(ns)
    stamps = Stamps(stamp_origin())
    early, late = [], []
    try:
        assert client.spin_until(lambda: client.pub.get_subscription_count() >= 1
                                 and client.subs["total"].get_publisher_count() >= 1, START_TIMEOUT), proc.log()
        # warm up: until the node answers on ~/total (both sides matched)
        for _ in range(int(START_TIMEOUT / 0.2)):
            t = stamps.fresh()
            client.publish(np.zeros(6), np.zeros(6), t)
            if client.spin_until(lambda: t in client.stamps_of("total"), 0.2):
                break
        else:
            raise AssertionError(f"the node never answered:\n{proc.log()}")

        # only ~/total has a reader: it is answered, each equal to the core's total
        for _ in range(5):
            q, qd, t = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6), stamps.fresh()
            client.publish(q, qd, t)
            assert client.spin_until(lambda: t in client.stamps_of("total"), ANSWER_TIMEOUT), proc.log()
            np.testing.assert_allclose(client.got["total"][-1].effort, expected(MODEL, q, qd, np.zeros(6))["total"],
                                       rtol=0, atol=1e-9)
            early.append((t, q, qd))

        # the five other outputs get readers now: once the node's writers have matched them (the
        # first sample answered on all five), every later sample reaches all six
        client.subscribe_late()
        assert client.spin_until(lambda: all(client.subs[n].get_publisher_count() >= 1 for n in LATE),
                                 START_TIMEOUT)
        for _ in range(int(START_TIMEOUT / 0.2)):
            t = stamps.fresh()
            client.publish(np.zeros(6), np.zeros(6), t)
            if client.spin_until(lambda: all(t in client.stamps_of(n) for n in JS_OUTPUTS)
                                 and client.got["effort_command"], 0.2):
                break
        else:
            raise AssertionError(f"the late readers never got a sample:\n{proc.log()}")
        for _ in range(5):
            q, qd, t = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6), stamps.fresh()
            n_cmd = len(client.got["effort_command"])
            client.publish(q, qd, t)
            assert client.spin_until(lambda: all(t in client.stamps_of(n) for n in JS_OUTPUTS)
                                     and len(client.got["effort_command"]) > n_cmd, ANSWER_TIMEOUT), proc.log()
            outs = {n: next(m for m in client.got[n] if stamp_ns(m.header.stamp) == t) for n in JS_OUTPUTS}
            outs["effort_command"] = client.got["effort_command"][n_cmd]
            check_outputs(outs, MODEL, q, qd, np.zeros(6), NAMES)
            late.append(t)

        proc.proc.send_signal(signal.SIGINT)
        assert client.spin_until(lambda: not proc.alive(), 30)
        rc, _ = proc.stop()
        assert rc == 0, proc.log()
    finally:
        client.close()
        proc.close()

    # the node's own bag takes every output of every sample, subscribed or not
    (bag,) = list(bag_dir.iterdir())
    parts = {}
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        for name in OUTPUTS:
            assert counts[f"{client.prefix}/{name}"] == counts[f"{client.prefix}/total"], name
        for conn, _, raw in reader.messages():
            if conn.topic == f"{client.prefix}/coriolis":
                m = reader.deserialize(raw, conn.msgtype)
                parts[stamp_ns(m.header.stamp)] = np.asarray(m.effort)
    for t, q, qd in early:
        np.testing.assert_allclose(parts[t], expected(MODEL, q, qd, np.zeros(6))["coriolis"], rtol=0, atol=1e-9)
    assert all(t in parts for t in late)
