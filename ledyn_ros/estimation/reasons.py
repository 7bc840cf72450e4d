"""Why the payload estimator does not use a joint state: the pipeline's codes
(``ledyn_ros.pipeline.reasons.Reason``, where they mean the same) and the estimator's own, in one
table of diagnostics keys. ROS-free. Kept apart from ``pipeline/reasons.py`` (whose codes are the
inverse_dynamics node's), so neither node's keys change with the other."""
from __future__ import annotations

from enum import Enum

from ledyn_ros.pipeline.reasons import Reason


class EstimatorReason(str, Enum):
    """The estimator's codes that the pipeline has no use for."""
    EMPTY_EFFORT = "empty_effort"            # a joint state without effort: nothing to estimate from
    NON_FINITE_ACCELERATION = "non_finite_acceleration"   # q̈ of the window overflows


# every reason the estimator counts, in the order diagnostics list them
REASONS = (Reason.MALFORMED, Reason.STAMP_RANGE, Reason.MISSING_JOINT, Reason.UNKNOWN_JOINT,
           Reason.DUPLICATE_JOINT, Reason.LENGTH_MISMATCH, Reason.EMPTY_POSITION, Reason.EMPTY_VELOCITY,
           EstimatorReason.EMPTY_EFFORT, Reason.NON_FINITE, Reason.STAMP_BACKWARDS, Reason.STAMP_REPEATED,
           EstimatorReason.NON_FINITE_ACCELERATION)
KEYS = tuple(r.value for r in REASONS)


class Refused(ValueError):
    """A joint state the estimator does not use: ``reason`` (one of KEYS), ``detail`` naming the field."""

    def __init__(self, reason, detail: str):
        self.reason = reason.value if isinstance(reason, Enum) else str(reason)
        if self.reason not in KEYS:
            raise ValueError(f"unknown reason {self.reason!r}")
        self.detail = detail
        super().__init__(f"{self.reason}: {detail}")
