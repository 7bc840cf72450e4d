"""Payloads on plain values: the frames a payload may be given in, the checks in the node's order,
the reason of a refusal and the model carrying one. A payload is (mass, com (3), inertia about the
COM (3x3 or 9), frame_id). ROS-free; the node's arm carrying one is
:meth:`ledyn_ros.pipeline.arm.Arm.with_payload`, the analyses' models :class:`PayloadRules`."""
from __future__ import annotations

import math

import numpy as np

from .reasons import Reason, Rejected

NO_PAYLOAD = (0.0, (0.0, 0.0, 0.0), (0.0,) * 9, "")   # (mass, com, inertia as 9 floats, frame)


def payload_frames(model, empty_frame: bool = False) -> tuple:
    """The ``header.frame_id`` values a payload may have for ``model``: a URDF model's frames fixed
    to its last moving link; a YAML model's last link and the hand frame of its URDF export.
    ``empty_frame``: also "" (read as the last link's frame), for recordings of other tools that
    leave frame_id empty; the node does not take it."""
    from ..dynamics.urdf_export import payload_message_frames
    frames = tuple(payload_message_frames(model))
    return ("", *frames) if empty_frame else frames


def checked_payload(mass, com, inertia, frame: str, frames) -> tuple:
    """(mass, com (3,), inertia (3, 3), frame) of a payload given in one of ``frames``; raises
    Rejected: ``payload_frame``, ``payload_non_finite``, ``payload_mass`` (negative), in that
    order. ``inertia``: 3x3 or 9 numbers. The physics of the inertia is checked by the model
    that takes it (:func:`payload_reason`)."""
    frames = tuple(frames)
    if frame not in frames:
        raise Rejected(Reason.PAYLOAD_FRAME, f"frame_id '{frame}' is not a frame fixed to the "
                                             f"last moving link; accepted: {', '.join(frames)}")
    mass = float(mass)
    com = np.array(com, dtype=np.float64).reshape(3)
    inertia = np.array(inertia, dtype=np.float64).reshape(3, 3)
    if not (math.isfinite(mass) and np.all(np.isfinite(com)) and np.all(np.isfinite(inertia))):
        raise Rejected(Reason.PAYLOAD_NON_FINITE, "mass, com or inertia contains NaN or inf")
    if mass < 0:
        raise Rejected(Reason.PAYLOAD_MASS, f"mass must be >= 0, got {mass}")
    return mass, com, inertia, frame


def payload_reason(exc) -> Reason:
    """The rejection reason of a PayloadError raised by ``RobotModel.with_payload``."""
    return Reason(exc.reason)


def inertia_of(ixx, ixy, ixz, iyy, iyz, izz) -> tuple:
    """The 9 entries of the symmetric inertia matrix of a message's six."""
    return (ixx, ixy, ixz, ixy, iyy, iyz, ixz, iyz, izz)


def carried(model, payload_model: str, mass, com, inertia, frame: str):
    """``model.carrying`` a payload as the node joins it (``payload_model``; the frame given to a
    URDF model only, "" meaning the last link); raises PayloadError."""
    return model.carrying(payload_model, mass, com=tuple(com), inertia=np.asarray(inertia, dtype=float).reshape(3, 3),
                          frame=frame if (frame and model.frames) else None)


class PayloadRules:
    """The node's payload rules for an analysis that keys payloads by value: ``refusal(payload)``
    (the reason's name, or None) and ``model_for(payload)`` (cached). ``empty_frame``: "" is the
    last link's frame (recordings of other tools; :func:`payload_frames`)."""

    def __init__(self, model, payload_model: str, empty_frame: bool = False):
        self.base, self.payload_model = model, payload_model
        self.frames = payload_frames(model, empty_frame)
        self._models: dict = {}

    def refusal(self, payload) -> str | None:
        mass, com, inertia = payload[:3]
        frame = payload[3] if len(payload) > 3 else ""
        try:
            checked_payload(mass, com, inertia, frame, self.frames)
            self.model_for(payload)
        except Rejected as r:
            return r.reason.value
        return None

    def model_for(self, payload):
        """The model carrying ``payload`` (mass, com, inertia 9[, frame]); raises Rejected for one
        the model refuses. A mass of 0 or less (none, or one refused) is the bare model."""
        key = tuple(payload)
        m = self._models.get(key)
        if m is None:
            if key[0] <= 0:
                m = self.base
            else:
                from ..dynamics import PayloadError
                try:
                    m = carried(self.base, self.payload_model, *key[:3], key[3] if len(key) > 3 else "")
                except PayloadError as exc:
                    raise Rejected(payload_reason(exc), str(exc)) from None
            self._models[key] = m
        return m
