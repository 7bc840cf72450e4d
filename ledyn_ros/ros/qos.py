"""QoS of every topic the node uses, in one place (doc/node.md lists them)."""
from __future__ import annotations

from rclpy.qos import (DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy,
                       qos_profile_sensor_data)

# joint_states: best effort, keep last 5 -- a late sample is worth less than the next one.
JOINT_STATES = qos_profile_sensor_data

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
