"""The node's joint_states callback in-process, CPU time per call: raw CDR in, the session, the six
outputs rendered and published to matched readers (PUMA 560, acceleration_cutoff_hz 20). The tree
under test is the one on PYTHONPATH, so two trees compare in alternating runs:

    PYTHONPATH=$PWD scripts/netns-run .venv/bin/python benchmarks/callback_cpu.py [BLOCKS]

Prints JSON: the median over BLOCKS (default 5) blocks of 4000 calls of the thread's CPU µs per call
(less sensitive than latency to a loaded machine)."""
import json
import statistics
import struct
import sys
import time

import numpy as np
import rclpy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from ledyn_ros.ros import qos
from ledyn_ros.ros.conversions import float_array, time_msg
from ledyn_ros.ros.inverse_dynamics_node import InverseDynamicsNode

rclpy.init()
node = InverseDynamicsNode(cli_args=["--ros-args", "-p", "acceleration_cutoff_hz:=20.0"])
sink = rclpy.create_node("hot_sink")
subs = [sink.create_subscription(JointState, f"/inverse_dynamics/{k}", lambda m: None, qos.OUTPUT)
        for k in ("total", "inertial", "coriolis", "gravity", "coriolis_error")]
subs.append(sink.create_subscription(Float64MultiArray, "/inverse_dynamics/effort_command", lambda m: None, qos.OUTPUT))
deadline = time.monotonic() + 20
pubs = list(node._pub.values()) + [node._pub_command, node._pub_error] if hasattr(node, "_pub") else list(node._outputs.publishers.values())
# the six outputs every tree has (a newer node's ~/friction goes unread, as in the base tree)
pubs = [p for p in pubs if p.topic_name in {s.topic_name for s in subs}]
while time.monotonic() < deadline and not all(p.get_subscription_count() for p in pubs):
    time.sleep(0.05)
assert all(p.get_subscription_count() for p in pubs)
names = [f"joint_{i}" for i in range(1, 7)]
rng = np.random.default_rng(1)
t0 = time.time_ns() - 10**9
msgs = []
for k in range(4000):
    m = JointState(); m.header.stamp = time_msg(t0 + k * 1_000_000); m.name = names
    m.position = float_array(rng.uniform(-1, 1, 6)); m.velocity = float_array(rng.uniform(-1, 1, 6))
    msgs.append(bytes(serialize_message(m)))
per = []
for block in range(int(sys.argv[1]) if len(sys.argv) > 1 else 5):
    base = (block + 1) * 10**10
    data = []
    for k, d in enumerate(msgs):      # fresh stamps per block: patch sec
        sec, nsec = struct.unpack_from("<iI", d, 4)
        b = bytearray(d); struct.pack_into("<iI", b, 4, sec + (block + 1) * 10, nsec); data.append(bytes(b))
    t = time.thread_time_ns()
    for d in data:
        node._on_joint_states(d)
    per.append((time.thread_time_ns() - t) / len(data) * 1e-3)
computed = node._session.stats.computed if hasattr(node, "_session") else node._stats.computed
print(json.dumps({"cpu_us_per_call": statistics.median(per), "blocks": per, "computed": computed}))
node.destroy_node(); sink.destroy_node(); rclpy.try_shutdown()
