"""QoS of every topic the node uses, in one place (doc/node.md lists them)."""
from __future__ import annotations

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)

# joint_states: sensor data -- best effort, volatile: a lost sample is not sent again, it is worth
# less than the next one. rclpy's qos_profile_sensor_data keeps the last 5; the node's reader keeps
# the last JOINT_STATES_DEPTH (parameter joint_states_depth), so that at 1 kHz a stall of the node
# of up to that many ms (or a sender's catch-up burst after one of its own) costs latency, not samples.
JOINT_STATES_DEPTH = 50


def joint_states(depth: int = JOINT_STATES_DEPTH) -> QoSProfile:
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=int(depth),
                      reliability=qos_profile_sensor_data.reliability,
                      durability=qos_profile_sensor_data.durability)


JOINT_STATES = joint_states()

# reference trajectories: reliable, a short queue.
REFERENCE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)

# latched topics (payload, robot_description): a node that starts late still gets the current value.
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
PAYLOAD = LATCHED
ROBOT_DESCRIPTION = LATCHED

# outputs: reliable, volatile -- matches reliable and best-effort subscribers alike.
OUTPUT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                    durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS = OUTPUT
