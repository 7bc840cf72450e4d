"""The arm the session computes for: a model, the joint names of its messages, the payload it
carries, and its one-state call — one immutable value, swapped as a whole, never mutated; and
the loading of a model as the node's parameters describe it. ROS-free.

    arm = Arm.of(bare, joint_names=[], whole=None)   # whole: the tree of a chain with held joints
    arm = arm.with_payload((mass, com, inertia, frame), "rigid_body")   # raises Rejected
    arm.dynamics.total(q, qd, qdd)
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass, replace

from ..dynamics import LedynError, OneState, PayloadError, load_model
from ..dynamics.errors import ModelError, ModelWarning
from ..dynamics.held import HeldChain, paper_payload_as_rigid
from ..dynamics.urdf_model import model_from_urdf, urdf_text
from .joints import PresentMatcher
from .payload import payload_frames, payload_reason
from .reasons import Reason, Rejected

DESCRIPTION_MAX_BYTES = 10 * 1024 * 1024      # a robot_description above this is refused unread
ERROR_MAX_CHARS = 500                         # error text put in diagnostics, logs and replies
URDF_DEFAULTS = {"root": None, "tip": None, "gravity": (0.0, 0.0, -9.81), "inertia_tolerance": 0.0}
URDF_PARAMS = {"root": "root_link", "tip": "tip_link", "gravity": "gravity", "inertia_tolerance": "inertia_tolerance"}


class ConfigError(ValueError):
    """A configuration that does not fit the model (the message names the parameter)."""


def bounded(text: str, limit: int = ERROR_MAX_CHARS) -> str:
    """``text`` cut to ``limit`` characters (saying how much was cut): an error message built from
    hostile input never becomes a huge diagnostics string."""
    text = str(text)
    if len(text) <= limit:
        return text
    return f"{text[:limit]}... [{len(text) - limit} more characters]"


def description_model(text, **urdf_options):
    """The model of a robot_description: URDF text only, never a model name or a file path (which
    ``load_model`` would take), at most DESCRIPTION_MAX_BYTES, loaded with ``urdf_options``
    (``model_from_urdf``'s root, tip, gravity, inertia_tolerance). Raises LedynError; the message
    never quotes the text beyond what the URDF parser reports, and is bounded."""
    if not isinstance(text, str):
        raise ModelError(f"must be a string, got {type(text).__name__}", source="robot_description")
    size = len(text.encode("utf-8", errors="surrogatepass"))
    if size > DESCRIPTION_MAX_BYTES:
        raise ModelError(f"{size} bytes is more than the {DESCRIPTION_MAX_BYTES} accepted",
                         source="robot_description")
    if urdf_text(text) is None:                  # '<' first, after blanks and a byte-order mark
        raise ModelError("is not URDF text (an XML document starting with '<'); model names and file "
                         "paths are not accepted here", source="robot_description")
    try:
        return model_from_urdf(text.encode("utf-8", errors="replace"), **urdf_options)
    except LedynError as exc:
        raise ModelError(bounded(str(exc))) from None


def load_arm_model(source, urdf_options: dict, description: bool = False) -> tuple:
    """(model, tree or None) from the ``model`` parameter (a name or a path) or, with
    ``description``, a robot_description text (:func:`description_model`), with the URDF options
    (root, tip, gravity, inertia_tolerance); the tree when the chain ``tip`` picks holds joints
    (see HeldChain). Raises LedynError, OSError, or ConfigError (URDF options on a YAML model).
    The model's notes are in ``model.warnings`` (not printed)."""
    opts = dict(urdf_options)
    if description:
        def load(**kw):
            return description_model(source, **kw)
    elif str(source).endswith((".urdf", ".xml")) or urdf_text(source) is not None:
        def load(**kw):
            return load_model(source, **kw)
    else:
        set_ = [URDF_PARAMS[k] for k, v in opts.items() if v != URDF_DEFAULTS[k]]
        if set_:
            raise ConfigError(f"parameter(s) {', '.join(set_)} apply to URDF models only, and "
                              f"'{str(source)[:60]}' is none")
        return load_model(source), None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ModelWarning)
        model = load(**opts)
        whole = None
        if model.locked and opts.get("tip") is not None:
            whole = load(**dict(opts, tip=None))
            if whole.serial or any(nm not in whole.joint_names for nm in model.joint_names):
                whole = None     # the tree did not branch after all: nothing held moves
    return model, whole


@dataclass(frozen=True)
class Arm:
    bare: object                   # RobotModel without payload
    model: object                  # the model with the current payload
    names: list                    # joint names in messages, model order
    frames: tuple                  # frame_ids a payload may be given in
    payload: tuple | None = None   # (mass, com, inertia, frame_id) of the last good payload
    payload_model: str = "rigid_body"
    dynamics: object = None        # the one-state call for ``model``, compiled (see _primed)
    whole: object = None           # a chain with held joints: the tree it is computed on (HeldChain)
    held: PresentMatcher | None = None   # those held joints, in joint_states

    @classmethod
    def of(cls, bare, joint_names=(), whole=None) -> "Arm":
        """The bare arm (no payload, not compiled: call ``with_payload``); raises ConfigError for
        ``joint_names`` (the names in messages, model order; empty: the model's) that do not fit."""
        names = list(joint_names) if joint_names else list(bare.joint_names)
        if len(names) != bare.n:
            raise ConfigError(f"parameter 'joint_names': {len(names)} names for the {bare.n} joints of "
                              f"model '{bare.name}'")
        # a URDF model names the frames fixed to its last moving link; a YAML model's last link
        # frame also goes by the name of the hand frame of its URDF export
        frames = payload_frames(bare)
        held = None
        if whole is not None:
            held = PresentMatcher([nm for nm in whole.joint_names if nm not in set(bare.joint_names)])
        return cls(bare, bare, names, frames, whole=whole, held=held)

    def with_payload(self, payload, payload_model: str) -> "Arm":
        """The same arm carrying ``payload`` (mass, com, inertia, frame) or none; raises Rejected.
        The model's kernels are compiled and its caches filled here, not on the next sample."""
        if payload is None:
            return replace(self, **self._primed(self.bare, self.whole), payload=None,
                           payload_model=payload_model)
        mass, com, inertia, frame = payload
        if frame not in self.frames:
            raise Rejected(Reason.PAYLOAD_FRAME, f"frame_id '{frame}' is not a frame fixed to the last "
                                                 f"moving link; accepted: {', '.join(self.frames)}")
        frame_arg = frame if self.bare.frames else None
        whole = self.whole
        try:
            model = self.bare.carrying(payload_model, mass, com=com, inertia=inertia, frame=frame_arg)
            if whole is not None and mass > 0:
                if payload_model == "paper":   # eq. 18 as the rigid body it adds, in the tip frame
                    c, I = paper_payload_as_rigid(self.bare, mass)
                    whole = whole.carrying("rigid_body", mass, com=c, inertia=I, frame=self.frames[0])
                else:
                    whole = whole.carrying("rigid_body", mass, com=com, inertia=inertia, frame=frame)
        except PayloadError as exc:
            raise Rejected(payload_reason(exc), str(exc)) from None
        return replace(self, **self._primed(model, whole), payload=payload, payload_model=payload_model)

    def _primed(self, model, whole) -> dict:
        """The Arm fields for ``model``: the model and its one-state call (on ``whole``, the tree
        with the same payload, when the chain holds joints that may move; they keep their held
        positions), its kernels traced and compiled to machine code now (numba,
        ``dynamics/jit.py``; ~2 s the first time, then loaded from the disk cache), not on a
        sample, where even the ~25 ms of tracing alone would drop the samples queued meanwhile."""
        if whole is None:
            dynamics = OneState(model)
        else:
            dynamics = HeldChain(model, whole)
            if isinstance(self.dynamics, HeldChain):
                dynamics.hold(self.dynamics.held().items())
        dynamics.compile()
        return {"model": model, "dynamics": dynamics}
