"""The node's outputs by name, and its ROS-side sinks (``pipeline.sinks.Sink``): the bag it records
and the Rerun viewer it streams to. A sample's outputs are rendered as CDR bytes once (kept in
``sample.memo``) and each goes only to its readers: with none of the six after ~/total read, no
bag and no viewer, the split is not even computed (nor the friction part)."""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticStatus, KeyValue

from ledyn_ros.bags import topics
from ledyn_ros.bags.stamps import sec_nanosec

from .cdr import CommandWriter, EffortStateWriter

# after ~/total, in the order they go out
OTHERS = topics.PARTS + (topics.EFFORT_COMMAND, topics.CORIOLIS_ERROR, topics.FRICTION)


class Outputs:
    """The node's seven per-sample publishers by output name (``publishers``: name -> publisher,
    ~/total first), publishing the CDR bytes of a ``session.Sample``."""

    def __init__(self, publishers: dict):
        self.publishers = dict(publishers)
        self.total_pub = self.publishers[topics.TOTAL]
        self.others = tuple((name, self.publishers[name]) for name in OTHERS)
        self._writers = None

    def _writers_for(self, names) -> tuple:
        w = self._writers
        if w is None or w[0] is not names:
            w = self._writers = (names, EffortStateWriter(names).render, CommandWriter(len(names)).render)
        return w

    def render(self, sample, name: str) -> bytes:
        """The bytes of output ``name`` of ``sample`` (rendered once, kept in ``sample.memo``)."""
        memo = sample.memo
        data = memo.get(name)
        if data is None:
            _, state, command = self._writers_for(sample.arm.names)
            if name == topics.EFFORT_COMMAND:
                data = command(sample.output(name))
            else:
                sec, nanosec = sec_nanosec(sample.t_ns)
                data = state(sec, nanosec, sample.output(name))
            memo[name] = data
        return data

    def publish_total(self, sample, record: bool) -> None:
        """~/total first (the latency that matters): rendered for a reader or the bag."""
        pub = self.total_pub
        count = pub.get_subscription_count()
        if count or record:
            _, state, _ = self._writers_for(sample.arm.names)
            sec, nanosec = sec_nanosec(sample.t_ns)
            data = sample.memo["total"] = state(sec, nanosec, sample.total)
            if count:
                pub.publish(data)

    def readers(self) -> list:
        """The readers now of the six other outputs (as ``others``): asked per sample, so a reader
        that arrives later gets the next sample."""
        return [pub.get_subscription_count() for _, pub in self.others]

    def publish_others(self, sample, readers) -> None:
        """The six others to their readers; the stamp and the writers looked up once."""
        memo, out = sample.memo, sample.outputs()
        _, state, command = self._writers_for(sample.arm.names)
        sec, nanosec = sec_nanosec(sample.t_ns)
        for (name, pub), count in zip(self.others, readers):
            if count:
                data = memo[name] = (command(out[name]) if name == topics.EFFORT_COMMAND
                                     else state(sec, nanosec, out[name] if name in out else sample.friction()))
                pub.publish(data)


class BagSink:
    """Records the node's outputs (and, through ``record``, its inputs and diagnostics) to an MCAP
    bag (``recording.BagRecorder``); a write that fails is said once, the node computes on."""
    wants_split = True

    def __init__(self, recorder, outputs: Outputs, now_ns, logger):
        self.recorder = recorder
        self.outputs = outputs
        self._now_ns = now_ns
        self._logger = logger
        self._status = f"recording to {getattr(recorder, 'path', '?')}"

    @property
    def status(self) -> str:
        rec = self.recorder
        if not getattr(rec, "ok", True) and not self._status.startswith("error"):
            self._status = f"error: {rec.error}"
        return self._status

    def record(self, topic: str, msg, log_time_ns: int, publish_time_ns: int) -> None:
        rec = self.recorder
        try:
            ok = rec.write(topic, msg, log_time_ns=log_time_ns, publish_time_ns=publish_time_ns)
        except Exception as exc:  # noqa: BLE001 - the contract says write never raises; be safe anyway
            ok, rec.error = False, str(exc)
        if ok is False and not getattr(rec, "ok", False) and not self._status.startswith("error"):
            self._status = f"error: {getattr(rec, 'error', 'write failed')}"
            self._logger.error(f"recording failed, still computing: {self._status}")

    def take(self, sample) -> None:
        """The sample's outputs (~/total alone when its split overflowed), stamped with its state's
        stamp, logged at the time they went out."""
        out = self.outputs
        t_pub = self._now_ns()
        names = (topics.TOTAL,) if sample.parts is None else (topics.TOTAL,) + OTHERS
        for name in names:
            self.record(out.publishers[name].topic_name, out.render(sample, name), t_pub, sample.t_ns)

    def close(self) -> None:
        self.recorder.close()


class RerunOutput:
    """Streams answered samples to a ``viz.rerun_sink.RerunSink`` (its own thread does the work: here
    a decimation check and a queue append, with the state the torques belong to)."""
    wants_split = True

    def __init__(self, sink):
        self.sink = sink

    @property
    def status(self) -> str:
        return self.sink.status

    @property
    def lost(self) -> bool:
        return bool(getattr(self.sink, "lost", False))

    def take(self, sample) -> None:
        p = sample.parts
        if p is None:
            return
        self.sink.log_sample(sample.t_ns, p.inertial, p.coriolis, p.gravity, sample.total,
                             sample.output(topics.CORIOLIS_ERROR), sample.q, sample.qd)

    def close(self) -> None:
        self.sink.close()


def open_recorder(bag_dir: str, prefix: str, logger, metadata: dict, endpoints):
    """A ``recording.BagRecorder`` in ``bag_dir`` with the ``ledyn_ros`` metadata and the topics
    ``endpoints`` ((publisher or subscription, message type, QoS) each); raises on failure."""
    from ledyn_ros.ros.recording import BagRecorder
    rec = BagRecorder(bag_dir, prefix=prefix, logger=logger)
    if not rec.ok:                   # an unwritable bag_dir: said once, the node computes on
        raise OSError(rec.error)
    rec.add_metadata("ledyn_ros", metadata)
    for ep, msg_type, profile in endpoints:
        rec.add_topic(ep.topic_name, msg_type, profile)
    return rec


def open_viewer(target: str, arm, node_name: str, max_rate: float, shared: str, markers: bool):
    """A ``viz.rerun_sink.RerunSink`` for ``arm`` (a ``pipeline.arm.Arm``); raises on failure."""
    from ledyn_ros.viz.rerun_sink import RerunSink
    if arm is None:
        raise RuntimeError("no model yet; rerun needs the joint names at start-up")
    return RerunSink(
        target, arm.names, app_id="ledyn_ros", prismatic=list(arm.bare.prismatic),
        model=arm.bare if arm.names == list(arm.bare.joint_names) else None,  # the 3D pose: the model's names
        recording_name=f"{arm.bare.name} {node_name} {time.strftime('%Y-%m-%d %H:%M:%S')}",
        recording_id=shared or None, max_rate_hz=max_rate,
        markers=markers,                           # reference points are sparse (a sweep): markers too
        show_prefixes=("sim",) if shared else ())


def diagnostic_status(name: str, session, sinks, node_values: dict) -> DiagnosticStatus:
    """The node's status: the session's diagnostics (``node_values``: what only the node knows),
    its level and one-line message."""
    st, arm = session.stats, session.arm
    recorder, error = node_values["recorder"], node_values["model_error"]
    viewer = sinks.get("rerun")
    if arm is None:
        level, message = DiagnosticStatus.ERROR, "no model: " + (error or "waiting for robot_description")
    elif recorder.startswith("error") or error:
        level, message = DiagnosticStatus.WARN, error or f"recorder {recorder}"
    elif viewer is not None and viewer.lost:
        level, message = DiagnosticStatus.WARN, "rerun viewer lost (reconnecting)"
    elif st.period_rejected:
        level, message = DiagnosticStatus.WARN, f"{st.period_rejected} message(s) rejected"
    elif st.period_inputs == 0:
        level, message = DiagnosticStatus.OK, f"no input on {session.config.state_source}"
    else:
        level, message = DiagnosticStatus.OK, "computing"
    return DiagnosticStatus(level=level, name=f"{name}: inverse dynamics", message=message,
                            hardware_id=arm.bare.name if arm else "",
                            values=[KeyValue(key=k, value=v) for k, v in session.diagnostics(node_values)])
