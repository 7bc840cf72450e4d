"""Why the pipeline does not answer a state or take a payload: :class:`Reason`, the codes that are
the keys of the node's ``rejected.*`` diagnostics and of the analysis's refusal counts, and
:class:`Rejected`, the exception that carries one with a detail naming the field. ROS-free."""
from __future__ import annotations

from enum import Enum


class Reason(str, Enum):
    """Why a message was rejected; the value is the key shown in diagnostics."""
    UNKNOWN_JOINT = "unknown_joint"          # names joints the model lacks, and misses some it needs
    MISSING_JOINT = "missing_joint"          # lacks joints the model needs (extra joints are fine)
    DUPLICATE_JOINT = "duplicate_joint"
    LENGTH_MISMATCH = "length_mismatch"      # an array whose length differs from the names'
    EMPTY_POSITION = "empty_position"
    EMPTY_VELOCITY = "empty_velocity"
    EMPTY_ACCELERATION = "empty_acceleration"
    NO_POINTS = "no_points"                  # a JointTrajectory without points
    NON_FINITE = "non_finite"                # NaN or inf in a value the node uses
    VELOCITY_LIMIT = "velocity_limit"        # |q̇| above velocity_limit_factor × the model's velocity limit
    POSITION_LIMIT = "position_limit"        # q further than position_limit_margin outside the model's limits
    STAMP_BACKWARDS = "stamp_backwards"
    STAMP_REPEATED = "stamp_repeated"        # joint_states: same stamp twice, no acceleration from it
    STALE_JOINT = "stale_joint"              # joint_states in parts: a joint not updated within the skew bound
    STAMP_RANGE = "stamp_range"              # no ROS time: nanosec >= 1e9, or stamp + time_from_start past int32 s
    STAMP_FUTURE = "stamp_future"            # further ahead of the node's clock than stamp_future_limit
    NO_MODEL = "no_model"                    # waiting for robot_description
    PAYLOAD_FRAME = "payload_frame"
    PAYLOAD_MASS = "payload_mass"
    PAYLOAD_NON_FINITE = "payload_non_finite"
    PAYLOAD_INERTIA = "payload_inertia"
    PAYLOAD_MODEL = "payload_model"          # the payload model cannot take it (eq. 18, massless hand)
    BAD_MODEL = "bad_model"                  # a robot_description that does not load
    MALFORMED = "malformed"                  # bytes that are no message of the topic's type
    UNAUTHORIZED = "unauthorized"            # payload/robot_description from a node not allowed to send it


class Rejected(ValueError):
    """A message the node does not answer: ``reason`` (a :class:`Reason`), ``detail`` (text)."""

    def __init__(self, reason: Reason, detail: str):
        self.reason = Reason(reason)
        self.detail = detail
        super().__init__(f"{self.reason.value}: {detail}")
