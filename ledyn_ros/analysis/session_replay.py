"""A node bag's recorded inputs run through the node's own session: what the node answered, again.

    from ledyn_ros.analysis.session_replay import replay
    r = replay("bags/inverse_dynamics_2026...")        # a bag the node recorded (record:=true)
    r.outputs["total"]          # (stamp or None, floats) per answered sample, in order, recomputed
    r.recorded["total"]         # the same as the bag holds them
    r.rejected, r.samples       # by reason, as the node counts them

The bag's metadata ``ledyn_ros`` holds the session's configuration (``pipeline.session.Config``)
and the model; each input is taken in file order — the order the node took them — with its log
time as the receive time (what the node used for an unstamped message and for the future-stamp
check). The outputs are the same floats as the node's, so a bag whose parameters did not change
while recording and whose clock did not jump (a simulated one) gives back its outputs bit for bit
(``test/test_session_replay.py``)."""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field, replace

from ..bags import topics
from ..bags.sources import open_bag
from ..dynamics import LedynError
from ..pipeline.arm import ConfigError, load_arm_model
from ..pipeline.reasons import Reason, Rejected
from ..pipeline.session import OUTPUTS, Config, Sample, Session
from ..pipeline.values import header_ns, payload_values, trajectory_values

OUTPUT_NAMES = frozenset(OUTPUTS)


def session_of(meta: dict, **overrides) -> tuple:
    """The node's session rebuilt from a bag's ``ledyn_ros`` metadata, its model loaded (raises
    LedynError/OSError for one that does not load here, ValueError for metadata without a model),
    and its URDF options. ``model: robot_description``: the model comes with the recorded
    robot_description."""
    import ast
    if not meta.get("model"):
        raise ValueError("the bag's metadata names no model (not recorded by the node?)")
    s = Session(replace(Config.from_metadata(meta), **overrides))
    opts = {k: ast.literal_eval(meta[f"urdf_{k}"]) for k in ("root", "tip", "gravity", "inertia_tolerance")
            if f"urdf_{k}" in meta}
    if meta["model"] != "robot_description":
        s.set_model(*load_arm_model(meta["model"], opts))
    return s, opts


@dataclass
class Replay:
    """What the replay found: per output the recomputed and the recorded sequences, in order, of
    (stamp, values) (stamp None for effort_command, which has none)."""
    session: Session | None = None
    outputs: dict = field(default_factory=lambda: {k: [] for k in OUTPUTS})
    recorded: dict = field(default_factory=lambda: {k: [] for k in OUTPUTS})
    rejected: Counter = field(default_factory=Counter)
    rejected_stamps: list = field(default_factory=list)    # (stamp ns or None, reason) of each rejected state
    diagnostics: dict | None = None                          # the last status the node recorded

    @property
    def samples(self) -> int:
        return len(self.outputs["total"])

    def mismatches(self) -> dict:
        """Per output, the count of samples that differ (values or order) or are missing; a bag
        recorded before the node had ``~/friction`` (none of it in the bag) is not held to it."""
        out = {}
        for k in OUTPUTS:
            a, b = self.outputs[k], self.recorded[k]
            if k == topics.FRICTION and not b:
                continue
            bad = sum(1 for x, y in zip(a, b) if x != y) + abs(len(a) - len(b))
            if bad:
                out[k] = bad
        return out


def _values(msg, kind: str) -> tuple:
    if kind == topics.EFFORT_COMMAND:
        return None, tuple(float(v) for v in msg.data)
    return header_ns(msg), tuple(float(v) for v in msg.effort)


def replay(path, **overrides) -> Replay:
    """See the module doc; ``overrides``: config values other than the bag's (what if)."""
    stream = open_bag(path)
    r = Replay()
    s = None
    for m in stream.messages():
        if s is None:
            meta = stream.metadata.get("ledyn_ros")
            if meta is None:
                continue
            s, urdf_options = session_of(meta, **overrides)
            r.session, from_description = s, meta["model"] == "robot_description"
        kind = topics.topic_kind(m.topic) or m.topic.rstrip("/").rsplit("/", 1)[-1]
        if kind in OUTPUT_NAMES:
            r.recorded[kind].append(_values(stream.decode(m), kind))
        elif kind == "joint_states":
            _state(r, s, stream.decode(m), m.log_time)
        elif kind == "reference":
            _reference(r, s, stream.decode(m), m.log_time)
        elif kind == "payload":
            s.stats.received["payload"] += 1
            s.set_payload(*payload_values(stream.decode(m)))
        elif kind == "robot_description" and from_description:
            s.stats.received["robot_description"] += 1
            try:
                s.set_model(*load_arm_model(stream.decode(m).data, urdf_options, description=True))
            except (LedynError, ConfigError):            # as the node: counted, the model stays
                s.refuse(Rejected(Reason.BAD_MODEL, "robot_description does not load"))
        elif m.topic == "/diagnostics":
            st = stream.decode(m).status
            if st:
                r.diagnostics = {kv.key: kv.value for kv in st[0].values}
    return r


def _state(r: Replay, s: Session, msg, t_rx: int) -> None:
    if not s.drives("joint_states"):
        return
    try:
        t = header_ns(msg)
    except Rejected as exc:
        _refused(r, s.refuse(exc), None)
        return
    _answer(r, s, s.joint_state(t, msg.name, msg.position, msg.velocity, t_rx), t)


def _reference(r: Replay, s: Session, msg, t_rx: int) -> None:
    if not s.drives("reference"):
        return
    try:
        values = trajectory_values(msg)
    except Rejected as exc:
        _refused(r, s.refuse(exc), None)
        return
    _answer(r, s, s.reference(*values, t_rx), values[0])


def _refused(r: Replay, exc: Rejected, t) -> None:
    r.rejected[exc.reason.value] += 1
    r.rejected_stamps.append((t, exc.reason.value))


def _answer(r: Replay, s: Session, out, t) -> None:
    """What the node does with the session's answer, its bag always recording (so the split is
    always computed): ~/total, then the split (an overflow rejects the sample after ~/total went
    out), then the five others, and the estimate moves on."""
    if out is None:
        return
    if out.__class__ is not Sample:
        _refused(r, out, t)
        return
    r.outputs["total"].append((out.t_ns, tuple(out.total)))
    split = out.split()
    if split.__class__ is Rejected:
        _refused(r, split, t)
        return
    for k in OUTPUTS[1:]:
        r.outputs[k].append((None if k == topics.EFFORT_COMMAND else out.t_ns, tuple(out.output(k))))
    s.commit(out)
