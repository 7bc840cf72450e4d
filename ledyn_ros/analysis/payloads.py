"""Payload messages (``geometry_msgs/InertiaStamped``) read offline the way the node takes them:
which frames it accepts, why it refuses one (the node's reasons), the model carrying one. Used by
the run analysis (``bag_tables``) and the states analysis (``states``) alike."""
from __future__ import annotations

import math

import numpy as np

def payload_frames(model) -> tuple:
    """The ``header.frame_id`` values a payload message may have for ``model``, as the node
    accepts them: a URDF model's frames fixed to its last moving link (``payload_frames``); for a
    YAML model its last link and the hand frame of its URDF export. The empty frame_id (what
    recorders that do not set one leave) is read offline as the last link's frame."""
    from ..dynamics.urdf_export import payload_message_frames
    return ("", *payload_message_frames(model))


def carrying(model, payload_model: str, payload):
    """``model.carrying`` for a payload (mass, com, inertia 9[, frame]) as the node calls it."""
    mass, com, inertia = payload[:3]
    frame = payload[3] if len(payload) > 3 else ""
    return model.carrying(payload_model, mass, com=tuple(com),
                          inertia=np.array(inertia, dtype=float).reshape(3, 3),
                          frame=frame if (frame and model.frames) else None)


def payload_refusal(owner, payload) -> str | None:
    """The node's rejection reason for ``payload`` given ``owner`` (with ``frames`` and
    ``model_for``), or None when it is taken, in the node's order: ``payload_frame`` for a frame
    not fixed to the last moving link, ``payload_non_finite``, ``payload_mass`` (negative), else
    the reason of the PayloadError the model raises (``PayloadError.reason``, the node's names)."""
    from ..dynamics import PayloadError
    mass, com, inertia = payload[:3]
    frame = payload[3] if len(payload) > 3 else ""
    if frame not in owner.frames:
        return "payload_frame"
    if not all(map(math.isfinite, (mass, *com, *inertia))):
        return "payload_non_finite"
    if mass < 0:
        return "payload_mass"
    try:
        owner.model_for(payload)
    except PayloadError as exc:
        return exc.reason
    return None


def payload_of(msg) -> tuple:
    """(mass, com, inertia as 9 floats, frame_id) of a geometry_msgs/InertiaStamped."""
    i = msg.inertia
    return (float(i.m), (float(i.com.x), float(i.com.y), float(i.com.z)),
            (float(i.ixx), float(i.ixy), float(i.ixz), float(i.ixy), float(i.iyy), float(i.iyz),
             float(i.ixz), float(i.iyz), float(i.izz)), str(msg.header.frame_id))


NO_PAYLOAD = (0.0, (0.0, 0.0, 0.0), (0.0,) * 9, "")
