"""The inverse-dynamics node: joint states (or a reference) and a payload in, split torques out.

    ros2 run ledyn_ros inverse_dynamics --ros-args --params-file config/inverse_dynamics.yaml

Wiring only: parameters become the configuration of a ``pipeline.Session`` (the node's rules,
ROS-free); a message is decoded into plain values (``cdr``, ``conversions``), sent through the
session, and what comes out is published (``node_outputs``) — F = D(q)q̈ + C(q, q̇) + G(q)
(report eq. 2), each part, the effort command, the report's Coriolis error and the joints'
friction (the model's ``<dynamics>``, beside F, never in ~/total). doc/node.md
documents parameters, topics, QoS and diagnostics.
"""
from __future__ import annotations

import gc
import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import InertiaStamped
from rclpy.clock import Clock, ClockChange, ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory

from ledyn_ros.bags import topics
from ledyn_ros.pipeline.arm import (DESCRIPTION_MAX_BYTES, ERROR_MAX_CHARS, URDF_DEFAULTS,  # noqa: F401 - tests
                                    bounded, description_model)
from ledyn_ros.pipeline.reasons import Reason, Rejected
from ledyn_ros.pipeline.session import Config, Sample, Session
from ledyn_ros.pipeline.sinks import Sinks
from ledyn_ros.pipeline.timeline import checked_ns

from . import qos
from .cdr import JointStateReader
from .conversions import stamp_ns, trajectory_values
from .graph import Gate, node_matches  # noqa: F401 - node_matches: tests import it from here
from .node_config import MODEL_ERRORS, PARAMS, SESSION_PARAMS, ConfigInputs
from .node_outputs import BagSink, Outputs, RerunOutput, diagnostic_status, open_recorder, open_viewer
from .params import FROM_DESCRIPTION, command_terms
from .runtime import StartupError, StopFlag, make_executor, run_node  # noqa: F401 - make_executor: benchmarks

NODE_NAME = "inverse_dynamics"
DRAIN_QUIET_S = 0.1                           # shutdown: the input queue is drained until this long
DRAIN_MAX_S = 0.5                             # without a message, for at most this long


class InverseDynamicsNode(ConfigInputs, Node):
    """See the module docstring and doc/node.md. Raises StartupError on a bad start-up parameter."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._last_warn: dict[str, float] = {}
        self._model_error = self._model_from = self._payload_from = ""
        self._staged_model = None              # a robot_description parameter checked, not yet applied
        self._js_reader = JointStateReader()   # joint_states arrive as CDR bytes (raw subscription)
        self._bag = None
        cfg = PARAMS.declare(self)
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        self._terms_given = tuple(cfg["command_terms"])
        self._warn_period = cfg["warn_period"]
        self._model_param = cfg["model"]
        self._urdf_options = {"root": cfg["root_link"] or None, "tip": cfg["tip_link"] or None,
                              "gravity": tuple(cfg["gravity"] or URDF_DEFAULTS["gravity"]),
                              "inertia_tolerance": cfg["inertia_tolerance"]}
        self._session = Session(Config(
            state_source=cfg["state_source"], command_terms=command_terms(cfg["state_source"], self._terms_given),
            joint_names=tuple(cfg["joint_names"]), **{k: cfg[k] for k in SESSION_PARAMS}), log=self._log)
        self._sinks = Sinks(log=self._log)
        # a simulated clock that jumps back (a sim reset) restarts the order checks and the estimate
        self._jump_handle = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1), on_clock_change=True),
            post_callback=self._on_time_jump)

        # the model: by name/path now, or from robot_description (parameter now, or topic later)
        self._description_sub = None
        if self._model_param == FROM_DESCRIPTION:
            if cfg["robot_description"]:
                try:
                    self._set_model(self._load(cfg["robot_description"], True), "robot_description parameter")
                except MODEL_ERRORS as exc:
                    raise StartupError(f"parameter 'robot_description': {exc}") from None
            else:
                self._description_sub = self.create_subscription(
                    String, FROM_DESCRIPTION, self._on_robot_description, qos.ROBOT_DESCRIPTION, raw=True)
                self.get_logger().info("waiting for a URDF on the robot_description topic")
        else:
            try:
                self._set_model(self._load(self._model_param), self._model_param)
            except MODEL_ERRORS as exc:
                raise StartupError(f"parameter 'model': {bounded(str(exc))}") from None

        # outputs by name (~/total first: it is published first, the latency that matters)
        pubs = {p: self.create_publisher(JointState, f"~/{p}", qos.OUTPUT) for p in (topics.TOTAL,) + topics.PARTS}
        pubs[topics.EFFORT_COMMAND] = self.create_publisher(Float64MultiArray, f"~/{topics.EFFORT_COMMAND}", qos.OUTPUT)
        pubs[topics.CORIOLIS_ERROR] = self.create_publisher(JointState, f"~/{topics.CORIOLIS_ERROR}", qos.OUTPUT)
        pubs[topics.FRICTION] = self.create_publisher(JointState, f"~/{topics.FRICTION}", qos.OUTPUT)
        self._outputs = Outputs(pubs)
        self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", qos.DIAGNOSTICS)
        # inputs as bytes: joint_states read in place (cdr.JointStateReader, several times cheaper than
        # rclpy's message objects); reference and payload deserialised here: garbage is counted (malformed)
        self._js_qos = qos.joint_states(cfg["joint_states_depth"])
        self._sub_js = None                     # only while used: driving the outputs, or recorded
        self._record_on = bool(cfg["record"])
        self.joint_states_subscription()
        self._sub_ref = self.create_subscription(JointTrajectory, topics.REFERENCE, self._on_reference,
                                                 qos.REFERENCE, raw=True)
        self._sub_payload = self.create_subscription(InertiaStamped, topics.PAYLOAD, self._on_payload,
                                                     qos.PAYLOAD, raw=True)
        # who may send payload / robot_description: from the graph cache, a message never waits in a callback
        self._gates = {"payload": Gate(self, "payload", self._sub_payload.topic_name, cfg["payload_publishers"],
                                       self._take_payload, self._refuse_gated)}
        if self._description_sub is not None:
            self._gates[FROM_DESCRIPTION] = Gate(self, FROM_DESCRIPTION, self._description_sub.topic_name,
                                                 cfg["robot_description_publishers"], self._take_description,
                                                 self._refuse_gated)
        for topic, key in (("payload", "payload_publishers"), (FROM_DESCRIPTION, "robot_description_publishers")):
            if not cfg[key] and (topic == "payload" or self._model_param == FROM_DESCRIPTION):
                self.get_logger().warning(f"any node may publish on {topic} (no DDS security here): set "
                                          f"{topic}_publishers to the nodes allowed")
        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        # on the steady clock: a simulated clock that pauses or goes back never stops the diagnostics
        self._diag_timer = self.create_timer(cfg["diagnostics_period"], self._publish_diagnostics,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))
        if cfg["record"]:
            self._start_recorder(cfg["bag_dir"])
        if cfg["rerun"]:
            self._start_rerun(cfg["rerun"], cfg["rerun_max_rate"], cfg["rerun_recording_id"].strip())
        arm, c = self._session.arm, self._session.config
        self._warn_inertial_feedback()      # before "ready:", the last line of the start-up
        self.get_logger().info(
            f"ready: model {arm.bare.name if arm else '(waiting for robot_description)'}, "
            f"state from {c.state_source}, payload model {c.payload_model}, command = {' + '.join(c.command_terms)}")

    def _log(self, level: str, text: str):
        # one call site per severity: rclpy fixes a call site's severity at its first call (a
        # warning after an info from one line raises "Logger severity cannot be changed")
        log = self.get_logger()
        if level == "info":
            log.info(text)
        elif level == "error":
            log.error(text)
        else:
            log.warning(text)

    # ---- states -------------------------------------------------------------------------------
    def _on_time_jump(self, jump):
        """rclpy's time-jump callback: the node's (simulated) clock went back, or sim time was switched
        on or off. Every input's stamps start a new timeline."""
        if jump.clock_change == ClockChange.ROS_TIME_NO_CHANGE and jump.delta.nanoseconds >= 0:
            return
        self._session.restart_timeline()
        self._session.clock_reset(f"the node's clock jumped by {jump.delta.nanoseconds * 1e-9:.6g} s"
                                  if jump.delta.nanoseconds < 0 else "the node's time source changed")

    def joint_states_subscription(self) -> None:
        """Subscribe to joint_states only when it is used: ``state_source`` joint_states or
        ``record`` on (a robot's joint_states at 1 kHz cost the node a callback each even when the
        reference drives it); ``state_source`` changes at run time, so the subscription follows."""
        want = self._record_on or self._session.config.state_source == "joint_states"
        if want and self._sub_js is None:
            self._sub_js = self.create_subscription(JointState, topics.JOINT_STATES, self._on_joint_states,
                                                    self._js_qos, raw=True)
        elif not want and self._sub_js is not None:
            self.destroy_subscription(self._sub_js)
            self._sub_js = None

    def _on_joint_states(self, data: bytes):
        t0 = time.perf_counter()
        t_rx = self._now_ns()
        s = self._session
        try:
            msg = self._js_reader.read(data)
        except Rejected as r:                         # bytes that are no JointState: never recorded
            if s.drives("joint_states"):
                self._rejected(s.refuse(r), "joint_states")
            return
        if self._bag is not None:
            self._record(self._sub_js.topic_name, data if msg.size == len(data) else data[:msg.size], t_rx,
                         max(msg.stamp_ns, 0))
        if not s.drives("joint_states"):
            return
        try:
            stamp = checked_ns(msg.sec, msg.nanosec, "header.stamp")
        except Rejected as r:
            self._rejected(s.refuse(r), "joint_states")
            return
        out = s.joint_state(stamp, msg.name, msg.position, msg.velocity, t_rx)
        if out.__class__ is Sample:
            self._answer(out, t0)
        elif out is not None:
            self._rejected(out, "joint_states")

    def _on_reference(self, data: bytes):
        t0 = time.perf_counter()
        t_rx = self._now_ns()
        s = self._session
        msg = self._deserialize(data, JointTrajectory)
        if msg.__class__ is Rejected:
            if s.drives("reference"):
                self._rejected(s.refuse(msg), "reference")
            return
        self._record(self._sub_ref.topic_name, msg, t_rx, max(stamp_ns(msg.header.stamp), 0))
        if not s.drives("reference"):
            return
        try:
            values = trajectory_values(msg)
        except Rejected as r:
            self._rejected(s.refuse(r), "reference")
            return
        out = s.reference(*values, t_rx)
        if out.__class__ is Sample:
            self._answer(out, t0)
        else:
            self._rejected(out, "reference")

    def _answer(self, sample: Sample, t0: float):
        """Publish ``sample``: ~/total first; the split only for a reader of the other six outputs or
        a sink (bag, viewer); then the sinks. A split that overflows is rejected: nothing moves."""
        sinks, outputs = self._sinks, self._outputs
        outputs.publish_total(sample, self._bag is not None)
        readers = outputs.readers()
        if sinks.wants_split or any(readers):
            split = sample.split()
            if split.__class__ is Rejected:            # cannot happen with a finite total; never publish it
                self._rejected(split, sample.source)
                sinks.take(sample)
                return
            outputs.publish_others(sample, readers)
        self._session.stats.timed(time.perf_counter() - t0)
        self._session.commit(sample)
        if sinks.items:
            sinks.take(sample)

    def _now_ns(self) -> int:
        # the node's clock (sim time when use_sim_time); the wall clock directly otherwise: it is cheaper
        return time.time_ns() if not self._sim_time else self.get_clock().now().nanoseconds

    # ---- rejections and diagnostics -----------------------------------------------------------
    def _rejected(self, r: Rejected, topic: str):
        """Say a rejection (counted by the session), at most once per warn_period and reason."""
        now = time.monotonic()
        key = r.reason.value
        last = self._last_warn.get(key)
        if last is None or now - last >= self._warn_period:
            self._last_warn[key] = now
            self.get_logger().warning(f"rejected {topic} message ({key}): {r.detail} "
                                      f"[{self._session.stats.rejected[key]} so far]")

    def received_total(self) -> int:
        """Messages taken on every input so far (garbage included)."""
        st = self._session.stats
        return sum(st.received.values()) + st.rejected[Reason.MALFORMED.value]

    def diagnostic_status(self) -> DiagnosticStatus:
        sinks = self._sinks
        return diagnostic_status(self.get_fully_qualified_name(), self._session, sinks, {
            "model_error": self._model_error, "model_from": self._model_from, "payload_from": self._payload_from,
            "recorder": sinks.status("bag"), "rerun": sinks.status("rerun")})

    def _publish_diagnostics(self):
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [self.diagnostic_status()]
        self._session.stats.new_period()
        self._pub_diag.publish(msg)
        t = stamp_ns(msg.header.stamp)
        self._record(self._pub_diag.topic_name, msg, t, t)

    # ---- recording and Rerun (modules written alongside; the node runs without them) ------------
    def _record(self, topic: str, msg, log_time_ns: int, publish_time_ns: int):
        if self._bag is not None:
            self._bag.record(topic, msg, log_time_ns, publish_time_ns)

    def _start_recorder(self, bag_dir: str):
        arm, c = self._session.arm, self._session.config
        # what the analysis needs to rebuild the session (analysis.session_replay)
        meta = {**c.metadata(), "model": self._model_param, "joint_names": ",".join(arm.names) if arm else "",
                **{f"urdf_{k}": repr(v) for k, v in self._urdf_options.items()}}
        endpoints = [(self._sub_js, JointState, self._js_qos), (self._sub_ref, JointTrajectory, qos.REFERENCE),
                     (self._sub_payload, InertiaStamped, qos.PAYLOAD)]
        if self._description_sub is not None:
            endpoints.append((self._description_sub, String, qos.ROBOT_DESCRIPTION))
        endpoints += [(p, Float64MultiArray if n == topics.EFFORT_COMMAND else JointState, qos.OUTPUT)
                      for n, p in self._outputs.publishers.items()]
        endpoints.append((self._pub_diag, DiagnosticArray, qos.DIAGNOSTICS))
        try:
            rec = open_recorder(bag_dir, NODE_NAME, self.get_logger(), meta, endpoints)
        except Exception as exc:  # noqa: BLE001 - ImportError or a bad bag_dir: compute anyway
            self._sinks.closed["bag"] = f"error: not recording: {exc}"
            self.get_logger().error(f"recording requested but not available: {exc}")
            return
        self._bag = BagSink(rec, self._outputs, self._now_ns, self.get_logger())
        self._sinks.add("bag", self._bag)
        self.get_logger().info(self._bag.status)

    def _start_rerun(self, target: str, max_rate: float, shared: str):
        try:
            sink = open_viewer(target, self._session.arm, self.get_fully_qualified_name(), max_rate, shared,
                               markers=self._session.config.state_source == "reference")
        except Exception as exc:  # noqa: BLE001 - ImportError or a viewer that is not there
            self._sinks.closed["rerun"] = f"error: {exc}"
            self.get_logger().error(f"rerun requested ({target}) but not available: {exc}")
            return
        if sink.note:
            self.get_logger().warning(f"rerun: {sink.note}")
        self._sinks.add("rerun", RerunOutput(sink))
        self.get_logger().info(f"rerun: {sink.status}")

    def close(self):
        """Close the bag and the Rerun sink (called on shutdown, after spinning stopped)."""
        self._bag = None
        try:
            self._sinks.close()
        except Exception as exc:  # noqa: BLE001
            print(f"{NODE_NAME}: closing: {exc}", file=sys.stderr)


def spin_until_stopped(node: "InverseDynamicsNode", executor, stop: StopFlag) -> None:
    """spin_once in a loop: EventsExecutor.spin() did not dispatch here (rclpy 7.1.6), spin_once does.
    After the signal, the messages already received are still answered and recorded: spinning goes
    on until no input arrived for DRAIN_QUIET_S (at most DRAIN_MAX_S, for a sender that never stops)."""
    executor.add_node(node)
    while not stop.stopped and rclpy.ok():
        executor.spin_once(timeout_sec=0.1)
    received = node.received_total()
    start = quiet_since = time.monotonic()
    while rclpy.ok():
        now = time.monotonic()
        if now - quiet_since >= DRAIN_QUIET_S or now - start >= DRAIN_MAX_S:
            break
        executor.spin_once(timeout_sec=0.01)
        if node.received_total() != received:
            received, quiet_since = node.received_total(), time.monotonic()


def _spin(node: "InverseDynamicsNode", stop: StopFlag) -> None:
    executor = make_executor(node.get_parameter("executor").value)
    # the ~40k objects of the start-up (rclpy, numpy, the compiled model) never die: keep them
    # out of the cyclic collector, whose full passes over them stalled the node for >10 ms
    gc.collect()
    gc.freeze()
    spin_until_stopped(node, executor, stop)


def main(argv=None) -> int:
    return run_node(NODE_NAME, InverseDynamicsNode, _spin, argv)


if __name__ == "__main__":
    sys.exit(main())
