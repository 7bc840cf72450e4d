"""The topics of a run and what each one is: the node's inputs and outputs, by name.

A bag of the node holds its inputs (``joint_states``, ``reference``, ``payload``) and its outputs
(``~/inertial``, ``~/coriolis``, ``~/gravity``, ``~/total``, ``~/coriolis_error``, each a
``sensor_msgs/JointState`` whose effort field carries the values and whose stamp is the stamp of
the state they were computed from, and ``~/effort_command``; ``~/friction``, the joints' friction
f_v·q̇ + f_c·sign(q̇) from the model's ``<dynamics>``, a JointState too, in bags since issue 24,
recognised as an output and never analysed as a state). A topic is recognised by its last
name part, so a node under another name or namespace is still read.
"""
from __future__ import annotations

JOINT_STATES = "joint_states"
REFERENCE = "reference"
PAYLOAD = "payload"
INPUT_KINDS = (JOINT_STATES, REFERENCE, PAYLOAD)
STATE_SOURCES = (JOINT_STATES, REFERENCE)       # the inputs that carry a state

PARTS = ("inertial", "coriolis", "gravity")      # the split; also what a sample needs to be analysed
TOTAL = "total"
CORIOLIS_ERROR = "coriolis_error"
EFFORT_COMMAND = "effort_command"
FRICTION = "friction"                            # no part of the split (F of eq. 2): beside it
OUTPUT_KINDS = PARTS + (TOTAL, CORIOLIS_ERROR, FRICTION)   # the JointState outputs
NEEDED = PARTS

NODE_NAMESPACE = "/inverse_dynamics"             # the node's default name: its outputs' prefix

# what the offline analysis decodes (``total`` is recomputed from the parts, never read)
DECODED = frozenset(INPUT_KINDS + PARTS + (CORIOLIS_ERROR,))


def topic_kind(topic: str) -> str | None:
    """What a topic is, from its last name part: an input, an output, or None (not analysed)."""
    last = topic.rstrip("/").rsplit("/", 1)[-1]
    return last if last in OUTPUT_KINDS or last in INPUT_KINDS else None


def output_topic(kind: str, namespace: str = NODE_NAMESPACE) -> str:
    """The full name of one of the node's outputs, e.g. ``/inverse_dynamics/total``."""
    return f"{namespace.rstrip('/')}/{kind}"
