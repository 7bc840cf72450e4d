"""The inverse-dynamics node: joint states (or a reference) and a payload in, split torques out.

    ros2 run ledyn_ros inverse_dynamics --ros-args --params-file config/inverse_dynamics.yaml

Messages are converted and checked at the edge (``conversions``); the core's one-state call
(:class:`ledyn_ros.dynamics.OneState`, from the checked floats) computes F = D(q)q̈ + C(q, q̇) + G(q)
(report eq. 2) and its three parts; the node publishes the total, each part, the effort command and
the report's Coriolis error. doc/node.md documents parameters, topics, QoS and diagnostics.
"""
from __future__ import annotations

import gc
import math
import sys
import time
import warnings
from dataclasses import dataclass, replace

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import InertiaStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockChange, ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory

from ledyn_ros.bags import topics
from ledyn_ros.bags.stamps import NS_PER_S, sec_nanosec
from ledyn_ros.dynamics import LedynError, OneState, PayloadError, load_model
from ledyn_ros.dynamics.errors import ModelWarning
from ledyn_ros.dynamics.held import HeldChain, paper_payload_as_rigid
from ledyn_ros.dynamics.metric import coriolis_error_list
from ledyn_ros.dynamics.urdf_export import payload_message_frames
from ledyn_ros.dynamics.urdf_model import model_from_urdf, urdf_text

from . import qos
from .params import FROM_DESCRIPTION, INVERSE_DYNAMICS, command_terms
from .runtime import StartupError, StopFlag, make_executor, run_node
from .cdr import CommandWriter, EffortStateWriter, JointStateReader
from .conversions import (AccelerationEstimator, JointMatcher, PresentMatcher, Reason, Rejected, StampOrder,
                          checked_ns,
                          joint_state_lists, payload_arrays, payload_reason, stamp_ns, trajectory_arrays)

NODE_NAME = "inverse_dynamics"
URDF_DEFAULTS = {"root": None, "tip": None, "gravity": (0.0, 0.0, -9.81), "inertia_tolerance": 0.0}
URDF_PARAMS = {"root": "root_link", "tip": "tip_link", "gravity": "gravity", "inertia_tolerance": "inertia_tolerance"}
PARTS = topics.PARTS
PARAMS = INVERSE_DYNAMICS
DESCRIPTION_MAX_BYTES = 10 * 1024 * 1024      # a robot_description above this is refused unread
ERROR_MAX_CHARS = 500                         # error text put in diagnostics, logs and replies
DRAIN_QUIET_S = 0.1                           # shutdown: the input queue is drained until this long
DRAIN_MAX_S = 0.5                             # without a message, for at most this long (a sender
                                              # that never stops: the stop stays within a second)

UNKNOWN_NODE_NAME = "_NODE_NAME_UNKNOWN_"      # what the ROS graph reports for a node not yet discovered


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
    from ledyn_ros.dynamics import ModelError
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


def node_matches(allowed, fqn: str) -> bool:
    """Whether the node ``fqn`` (fully qualified: /ns/name) is in ``allowed``: entries starting with
    '/' are fully qualified names, the others match the node's name in any namespace."""
    name = fqn.rsplit("/", 1)[-1]
    return any(a == fqn if a.startswith("/") else a == name for a in allowed)



# ---- the arm the node computes for: swapped as a whole, never mutated --------------------------
@dataclass(frozen=True)
class Arm:
    bare: object                   # RobotModel without payload
    model: object                  # the model with the current payload
    names: list                    # joint names in messages, model order
    matcher: JointMatcher
    frames: tuple                  # frame_ids a payload may be given in
    payload: tuple | None = None   # (mass, com, inertia, frame_id) of the last good payload message
    payload_model: str = "rigid_body"
    dynamics: object = None        # the one-state call for ``model``, compiled (see _primed)
    whole: object = None           # a chain with held joints: the tree it is computed on (HeldChain)
    held: PresentMatcher | None = None   # those held joints, in joint_states

    @classmethod
    def of(cls, bare, joint_names, whole=None):
        names = list(joint_names) if joint_names else list(bare.joint_names)
        if len(names) != bare.n:
            raise StartupError(f"parameter 'joint_names': {len(names)} names for the {bare.n} joints of "
                               f"model '{bare.name}'")
        # a URDF model names the frames fixed to its last moving link; a YAML model's last link
        # frame also goes by the name of the hand frame of its URDF export
        frames = payload_message_frames(bare)
        held = None
        if whole is not None:
            held = PresentMatcher([nm for nm in whole.joint_names if nm not in set(bare.joint_names)])
        return cls(bare, bare, names, JointMatcher(names), frames, whole=whole, held=held)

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


class Stats:
    """Counters for diagnostics; the per-period ones are reset at each status."""

    def __init__(self):
        self.rejected = {r.value: 0 for r in Reason}
        self.received = {"joint_states": 0, "reference": 0, "payload": 0, "robot_description": 0}
        self.computed = 0
        self.not_estimated = 0
        self.clock_resets = 0
        self.period_start = time.monotonic()
        self.period_inputs = 0
        self.period_computed = 0
        self.period_rejected = 0
        self.period_time_sum = 0.0
        self.period_time_max = 0.0

    def new_period(self):
        self.period_start = time.monotonic()
        self.period_inputs = self.period_computed = self.period_rejected = 0
        self.period_time_sum = self.period_time_max = 0.0


class InverseDynamicsNode(Node):
    """See the module docstring and doc/node.md. Raises StartupError on a bad start-up parameter."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._stats = Stats()
        self._last_warn: dict[str, float] = {}
        self._model_error = ""
        self._arm: Arm | None = None
        self._pending_payload = None           # a payload heard before the model arrived
        self._staged_model = None              # a robot_description parameter checked, not yet applied
        self._writers = None                   # CDR templates of the outputs, for the current joint names
        self._js_reader = JointStateReader()   # joint_states arrive as CDR bytes (raw subscription)
        self._sim_time = False
        self._order = {}                       # StampOrder per state input
        self._model_from = ""                  # the node(s) the current model / payload came from
        self._payload_from = ""
        self._recorder = None
        self._recorder_status = "off"
        self._sink = None
        self._sink_status = "off"

        cfg = PARAMS.declare(self)
        self._sim_time = bool(self.get_parameter("use_sim_time").value)
        self._state_source = cfg["state_source"]
        self._payload_model = cfg["payload_model"]
        self._terms_given = tuple(cfg["command_terms"])
        self._terms = command_terms(self._state_source, self._terms_given)
        self._warn_period = cfg["warn_period"]
        self._joint_names = list(cfg["joint_names"])
        self._model_param = cfg["model"]
        self._urdf_options = {"root": cfg["root_link"] or None, "tip": cfg["tip_link"] or None,
                              "gravity": tuple(cfg["gravity"] or URDF_DEFAULTS["gravity"]),
                              "inertia_tolerance": cfg["inertia_tolerance"]}
        self._accel = AccelerationEstimator(0, cfg["acceleration_cutoff_hz"], cfg["acceleration_max_dt"])
        self._future_limit_ns = int(cfg["stamp_future_limit"] * 1e9)
        self._order = {src: StampOrder(int(cfg["clock_reset_step"] * 1e9), cfg["clock_reset_after"])
                       for src in topics.STATE_SOURCES}
        self._allowed = {"payload": list(cfg["payload_publishers"]),
                         FROM_DESCRIPTION: list(cfg["robot_description_publishers"])}
        # a simulated clock that jumps back (a sim reset) restarts the order checks and the estimate
        self._jump_handle = self.get_clock().create_jump_callback(
            JumpThreshold(min_forward=None, min_backward=Duration(nanoseconds=-1), on_clock_change=True),
            post_callback=self._on_time_jump)

        # the model: by name/path now, or from robot_description (parameter now, or topic later)
        self._description_sub = None
        if self._model_param == FROM_DESCRIPTION:
            if cfg["robot_description"]:
                try:
                    self._set_model(self._load(cfg["robot_description"], description=True),
                                    "robot_description parameter")
                except (LedynError, ImportError) as exc:
                    raise StartupError(f"parameter 'robot_description': {exc}") from None
            else:
                self._description_sub = self.create_subscription(
                    String, FROM_DESCRIPTION, self._on_robot_description, qos.ROBOT_DESCRIPTION, raw=True)
                self.get_logger().info("waiting for a URDF on the robot_description topic")
        else:
            try:
                bare = self._load(self._model_param)
            except (LedynError, ImportError, OSError) as exc:
                raise StartupError(f"parameter 'model': {bounded(str(exc))}") from None
            self._set_model(bare, self._model_param)

        # outputs (~/total first: it is published first, the latency that matters)
        self._pub = {p: self.create_publisher(JointState, f"~/{p}", qos.OUTPUT)
                     for p in (topics.TOTAL,) + PARTS}
        self._pub_command = self.create_publisher(Float64MultiArray, f"~/{topics.EFFORT_COMMAND}", qos.OUTPUT)
        self._pub_error = self.create_publisher(JointState, f"~/{topics.CORIOLIS_ERROR}", qos.OUTPUT)
        self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", qos.DIAGNOSTICS)
        # the five outputs after ~/total, in the order they go out
        self._others = tuple(self._pub[p] for p in PARTS) + (self._pub_command, self._pub_error)
        # inputs
        # joint_states as bytes: cdr.JointStateReader reads them in place (several times cheaper than
        # rclpy's message objects); the outputs go out as bytes too (cdr.EffortStateWriter)
        self._js_qos = qos.joint_states(cfg["joint_states_depth"])
        self._sub_js = self.create_subscription(JointState, topics.JOINT_STATES, self._on_joint_states,
                                                self._js_qos, raw=True)
        # reference and payload as bytes too, deserialised here: garbage is counted (malformed)
        self._sub_ref = self.create_subscription(JointTrajectory, topics.REFERENCE, self._on_reference,
                                                 qos.REFERENCE, raw=True)
        self._sub_payload = self.create_subscription(InertiaStamped, topics.PAYLOAD, self._on_payload,
                                                     qos.PAYLOAD, raw=True)
        for topic, allowed in self._allowed.items():
            if not allowed and (topic == "payload" or self._model_param == FROM_DESCRIPTION):
                self.get_logger().warning(f"any node may publish on {topic} (no DDS security here): set "
                                          f"{topic}_publishers to the nodes allowed")

        self.add_on_set_parameters_callback(self._check_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        # on the steady clock: a simulated clock that pauses or goes back never stops the diagnostics
        self._diag_timer = self.create_timer(cfg["diagnostics_period"], self._publish_diagnostics,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))

        if cfg["record"]:
            self._start_recorder(cfg["bag_dir"])
        self._cfg_rerun_rate, self._cfg_rerun_id = cfg["rerun_max_rate"], cfg["rerun_recording_id"].strip()
        if cfg["rerun"]:
            self._start_rerun(cfg["rerun"])
        arm = self._arm
        self._warn_inertial_feedback()      # before "ready:", the last line of the start-up
        self.get_logger().info(
            f"ready: model {arm.bare.name if arm else '(waiting for robot_description)'}, "
            f"state from {self._state_source}, payload model {self._payload_model}, "
            f"command = {' + '.join(self._terms)}")

    # ---- parameters -------------------------------------------------------------------------
    def _check_parameters(self, params) -> SetParametersResult:
        """Refuse a bad run-time value with a reason (type, range and read-only are rclpy's checks)."""
        self._staged_model = None
        refused = PARAMS.refuse(params)
        if refused is not None:
            return refused
        for p in params:
            if p.name == "payload_model" and self._arm is not None and self._arm.payload is not None:
                try:
                    self._arm.with_payload(self._arm.payload, p.value)
                except Rejected as r:
                    return SetParametersResult(successful=False,
                                               reason=f"payload_model {p.value!r} cannot carry the "
                                                      f"current payload: {r.detail}")
            if p.name == "robot_description" and p.value and self._model_param == FROM_DESCRIPTION:
                try:
                    bare = self._load(p.value, description=True)
                    Arm.of(bare[0], self._joint_names, bare[1])
                except (LedynError, ImportError, StartupError) as exc:
                    detail = bounded(str(exc))
                    self._model_failed(f"robot_description parameter: {detail}")
                    return SetParametersResult(successful=False, reason=f"robot_description: {detail}")
                self._staged_model = bare
        return SetParametersResult(successful=True)

    def _warn_inertial_feedback(self):
        if self._state_source == topics.JOINT_STATES and "inertial" in self._terms:
            self.get_logger().warning(
                "~/effort_command includes the inertial part D(q)q̈ with q̈ differenced from the measured "
                "joint_states: sent to the arm measured, this feeds its own acceleration back into it "
                "(tracking degrades, or the arm diverges). Feed-forward from the reference (state_source:=reference), or "
                "leave command_terms empty (coriolis + gravity with joint_states).")

    def _apply_parameters(self, params):
        for p in params:
            if p.name == "state_source" and p.value != self._state_source:
                self._state_source = p.value
                self._restart_timeline()
                self._terms = command_terms(self._state_source, self._terms_given)
                self._warn_inertial_feedback()
            elif p.name == "payload_model":
                self._payload_model = p.value
                if self._arm is not None:
                    self._arm = self._arm.with_payload(self._arm.payload, p.value)
            elif p.name == "command_terms":
                self._terms_given = tuple(p.value)
                self._terms = command_terms(self._state_source, self._terms_given)
                self._warn_inertial_feedback()
            elif p.name == "acceleration_cutoff_hz":
                self._accel.cutoff_hz = float(p.value)
            elif p.name == "acceleration_max_dt":
                self._accel.max_dt = float(p.value)
            elif p.name == "warn_period":
                self._warn_period = float(p.value)
            elif p.name == "stamp_future_limit":
                self._future_limit_ns = int(p.value * 1e9)
            elif p.name == "clock_reset_step":
                for order in self._order.values():
                    order.reset_step_ns = int(p.value * 1e9)
            elif p.name == "clock_reset_after":
                for order in self._order.values():
                    order.reset_after = int(p.value)
            elif p.name == "robot_description" and self._staged_model is not None:
                self._set_model(self._staged_model, "robot_description parameter")
                self._staged_model = None
            self.get_logger().info(f"parameter {p.name} set to {p.value!r}")

    # ---- model and payload --------------------------------------------------------------------
    def _load(self, source, description: bool = False) -> tuple:
        """(model, tree or None) from the ``model`` parameter (a name or a path) or, with
        ``description``, a robot_description (``description_model``), with the URDF options of the
        parameters; the tree when the chain ``tip_link`` picks holds joints (see HeldChain)."""
        opts = self._urdf_options
        if description:
            def load(**kw):
                return description_model(source, **kw)
        elif str(source).endswith((".urdf", ".xml")) or urdf_text(source) is not None:
            def load(**kw):
                return load_model(source, **kw)
        else:
            set_ = [URDF_PARAMS[k] for k, v in opts.items() if v != URDF_DEFAULTS[k]]
            if set_:
                raise StartupError(f"parameter(s) {', '.join(set_)} apply to URDF models only, and "
                                   f"'{str(source)[:60]}' is none")
            return load_model(source), None
        with warnings.catch_warnings():            # logged below, not printed
            warnings.simplefilter("ignore", ModelWarning)
            model = load(**opts)
            whole = None
            if model.locked and opts["tip"] is not None:
                whole = load(**dict(opts, tip=None))
                if whole.serial or any(nm not in whole.joint_names for nm in model.joint_names):
                    whole = None     # the tree did not branch after all: nothing held moves
        for note in model.warnings:
            self.get_logger().warning(f"model '{model.name}': {bounded(note)}")
        return model, whole

    def _set_model(self, loaded, origin: str):
        """Take ``loaded`` (model, tree or None) as the model (raises StartupError on joint_names
        that do not fit it)."""
        bare, whole = loaded
        arm = Arm.of(bare, self._joint_names, whole)
        payload = self._arm.payload if self._arm is not None else None
        if self._pending_payload is not None:
            payload, self._pending_payload = self._pending_payload, None
        try:
            arm = arm.with_payload(payload, self._payload_model)
        except Rejected as r:
            self._reject(r, "payload")
            arm = arm.with_payload(None, self._payload_model)
        self._accel = AccelerationEstimator(bare.n, self._accel.cutoff_hz, self._accel.max_dt)
        self._arm = arm
        self._model_from = origin
        self._model_error = ""
        held = f"; held off the chain: {', '.join(arm.held.joint_names)}" if arm.held is not None else ""
        self.get_logger().info(f"model '{bare.name}' ({bare.n} joints: {', '.join(arm.names)}) from {origin}; "
                               f"payload frames {', '.join(arm.frames)}{held}")

    def _model_failed(self, message: str):
        self._model_error = bounded(message)
        self._stats.rejected[Reason.BAD_MODEL.value] += 1
        self.get_logger().error(f"model not loaded, keeping the previous one: {self._model_error}")

    @staticmethod
    def _deserialize(data: bytes, msg_type):
        """A message of ``msg_type`` from a raw subscription's bytes; raises Rejected (malformed) for
        bytes that are none. Such bytes are never recorded."""
        try:
            return deserialize_message(data, msg_type)
        except Exception as exc:  # noqa: BLE001 - whatever the C layer raises for bad bytes
            raise Rejected(Reason.MALFORMED, f"{len(data)} bytes that are no {msg_type.__name__}: "
                                             f"{bounded(str(exc), 200)}") from None

    def _publishers_of(self, topic: str, sub) -> str:
        """The publishers on ``topic`` (fully qualified node names, comma separated); raises Rejected
        (unauthorized) when one of them is not allowed to send it. rclpy hands no publisher identity
        with a message, so a sample is taken only while every publisher matched is allowed. A
        publisher whose data outruns its discovery is waited for a moment."""
        allowed = self._allowed[topic]
        deadline = time.monotonic() + 0.5
        while True:
            infos = self.get_publishers_info_by_topic(sub.topic_name)
            # a publisher's endpoint can be known before its node's name (the graph's discovery info
            # comes on a topic of its own): that name is waited for too
            unnamed = any(i.node_name == UNKNOWN_NODE_NAME for i in infos)
            fqns = sorted({(i.node_namespace.rstrip("/") + "/" + i.node_name) for i in infos
                           if i.node_name != UNKNOWN_NODE_NAME})
            if (not unnamed and (fqns or not allowed)) or time.monotonic() > deadline:
                break
            time.sleep(0.02)
        if not allowed:
            return ",".join(fqns) or "(unknown)"
        bad = [f for f in fqns if not node_matches(allowed, f)]
        if bad or not fqns:
            raise Rejected(Reason.UNAUTHORIZED, f"{topic} from {', '.join(bad) or 'an unknown publisher'}, "
                                                f"not in {topic}_publishers {allowed}")
        return ",".join(fqns)

    def _on_robot_description(self, data: bytes):
        t_rx = self._now_ns()
        self._stats.received["robot_description"] += 1
        if len(data) > DESCRIPTION_MAX_BYTES + 64:      # not even decoded (nor recorded)
            self._model_failed(f"robot_description topic: {len(data)} bytes is more than the "
                               f"{DESCRIPTION_MAX_BYTES} accepted")
            return
        try:
            msg = self._deserialize(data, String)
        except Rejected as r:
            self._reject(r, FROM_DESCRIPTION)
            return
        self._record(self._description_sub, msg, t_rx, t_rx)
        if self.get_parameter("robot_description").value:
            return                                   # the parameter, when set, wins over the topic
        try:
            sender = self._publishers_of(FROM_DESCRIPTION, self._description_sub)
        except Rejected as r:
            self._reject(r, FROM_DESCRIPTION)
            return
        try:
            bare = self._load(msg.data, description=True)
            self._set_model(bare, f"robot_description topic (from {sender})")
        except (LedynError, ImportError, StartupError) as exc:
            self._model_failed(f"robot_description topic: {exc}")

    def _on_payload(self, data: bytes):
        t_rx = self._now_ns()
        self._stats.received["payload"] += 1
        try:
            msg = self._deserialize(data, InertiaStamped)
        except Rejected as r:
            self._reject(r, "payload")
            return
        self._record(self._sub_payload, msg, t_rx, max(stamp_ns(msg.header.stamp), 0))
        arm = self._arm
        try:
            sender = self._publishers_of("payload", self._sub_payload)
            frames = arm.frames if arm is not None else (msg.header.frame_id,)
            mass, com, inertia = payload_arrays(msg, frames)
            payload = (mass, com, inertia, msg.header.frame_id)
            if arm is None:                          # checked again against the model when it arrives
                self._pending_payload = payload
                self._payload_from = sender
                return
            self._arm = arm.with_payload(payload, self._payload_model)
        except Rejected as r:
            self._reject(r, "payload")
            return
        self._payload_from = sender
        self.get_logger().info(f"payload {mass} kg at {com.tolist()} in {msg.header.frame_id} "
                               f"({self._payload_model}) from {sender}")

    # ---- states -------------------------------------------------------------------------------
    def _counts(self, source: str) -> bool:
        """Count an input; True if it drives the outputs (``state_source``). One that does not is
        neither answered nor rejected."""
        self._stats.received[source] += 1
        if self._state_source != source:
            return False
        self._stats.period_inputs += 1
        return True

    def _check_time(self, source: str, t: int, allow_repeat: bool) -> bool:
        """Raises Rejected for a stamp too far ahead of the node's clock or out of order; True when
        the stamp starts a new timeline (a clock reset, see StampOrder)."""
        limit = self._future_limit_ns
        if limit > 0:
            now = self._now_ns()
            if now > 0 and t - now > limit:
                raise Rejected(Reason.STAMP_FUTURE, f"stamp {t} ns is {(t - now) * 1e-9:.3g} s ahead of the "
                                                    f"node's clock (stamp_future_limit {limit * 1e-9:g} s)")
        return self._order[source].check(t, allow_repeat)

    def _accepted(self, source: str, t: int, reset: bool):
        """An answered sample moves the order check; a clock reset is counted and said."""
        if reset:
            last = self._order[source].last
            self._clock_reset(f"{source} stamps went back from {last} to {t} ns")
        self._order[source].accept(t)

    def _clock_reset(self, why: str):
        self._stats.clock_resets += 1
        self.get_logger().warning(f"clock reset ({why}): order check and acceleration estimate restarted "
                                  f"[{self._stats.clock_resets} so far]")

    def _restart_timeline(self):
        for order in self._order.values():
            order.reset()
        self._accel.reset()

    def _on_time_jump(self, jump):
        """rclpy's time-jump callback: the node's (simulated) clock went back, or sim time was switched
        on or off. Every input's stamps start a new timeline."""
        if jump.clock_change == ClockChange.ROS_TIME_NO_CHANGE and jump.delta.nanoseconds >= 0:
            return
        self._restart_timeline()
        self._clock_reset(f"the node's clock jumped by {jump.delta.nanoseconds * 1e-9:.6g} s"
                          if jump.delta.nanoseconds < 0 else "the node's time source changed")

    def _model_or_reject(self) -> Arm:
        arm = self._arm
        if arm is None:
            raise Rejected(Reason.NO_MODEL, "no model yet (waiting for robot_description)")
        return arm

    def _on_joint_states(self, data: bytes):
        t0 = time.perf_counter()
        t_rx = self._now_ns()
        try:
            msg = self._js_reader.read(data)
        except Rejected as r:                         # bytes that are no JointState: never recorded
            if self._counts("joint_states"):
                self._reject(r, "joint_states")
            return
        if self._recorder is not None:
            self._record(self._sub_js, data if msg.size == len(data) else data[:msg.size], t_rx,
                         max(msg.stamp_ns, 0))
        if not self._counts("joint_states"):
            return
        try:
            stamp = checked_ns(msg.sec, msg.nanosec, "header.stamp")
            arm = self._model_or_reject()
            q, qd = joint_state_lists(msg, arm.matcher)
            if arm.held is not None:                  # joints off the chain: their latest position
                pos = msg.position
                arm.dynamics.hold([(nm, pos[i]) for nm, i in arm.held.pairs(msg.name)])
            t = stamp or t_rx                         # receive time when the stamp is zero
            reset = self._check_time("joint_states", t, allow_repeat=False)   # no acceleration from a repeat
            qdd, estimated, pending = self._accel.estimate(t, qd, restart=reset)
        except Rejected as r:
            self._reject(r, "joint_states")
            return
        if not self._compute(arm, t, q, qd, qdd, t0):
            return                                    # rejected: neither the estimate nor the order moves
        self._accel.commit(pending)
        self._accepted("joint_states", t, reset)
        if not estimated:
            self._stats.not_estimated += 1

    def _on_reference(self, data: bytes):
        t0 = time.perf_counter()
        t_rx = self._now_ns()
        try:
            msg = self._deserialize(data, JointTrajectory)
        except Rejected as r:
            if self._counts("reference"):
                self._reject(r, "reference")
            return
        self._record(self._sub_ref, msg, t_rx, max(stamp_ns(msg.header.stamp), 0))
        if not self._counts("reference"):
            return
        try:
            stamp = checked_ns(msg.header.stamp.sec, msg.header.stamp.nanosec, "header.stamp")
            arm = self._model_or_reject()
            q, qd, qdd, from_start = trajectory_arrays(msg, arm.matcher)
            t = (stamp or t_rx) + from_start         # the time the first point describes
            if not -2**31 <= t // NS_PER_S < 2**31:
                raise Rejected(Reason.STAMP_RANGE, f"header stamp + time_from_start = {t} ns is out of "
                                                   "the range of a ROS time (int32 seconds)")
            reset = self._check_time("reference", t, allow_repeat=True)
        except Rejected as r:
            self._reject(r, "reference")
            return
        if self._compute(arm, t, q.tolist(), qd.tolist(), qdd.tolist(), t0):
            self._accepted("reference", t, reset)

    def _compute(self, arm: Arm, t_ns: int, q: list, qd: list, qdd: list, t0: float) -> bool:
        """q, qd (checked finite) and qdd as float lists, in model order. False: rejected (counted),
        nothing published."""
        if not all(map(math.isfinite, qdd)):         # q̈ of an absurd velocity step overflows
            self._reject(Rejected(Reason.NON_FINITE, "acceleration estimate overflows to inf"),
                         self._state_source)
            return False
        dyn = arm.dynamics
        # ~/total first, from the plain RNEA pass (60 % of the split's work): the latency that
        # matters. The parts follow from the split pass; their sum equals it to rounding.
        total = dyn.total(q, qd, qdd)
        if not all(map(math.isfinite, total)):       # e.g. overflow at absurd speeds: publish no NaN
            self._reject(Rejected(Reason.NON_FINITE, "torques overflow to inf/NaN"), self._state_source)
            return False
        sec, nanosec = sec_nanosec(t_ns)
        w = self._writers
        if w is None or w[0] is not arm.names:
            w = self._writers = (arm.names, EffortStateWriter(arm.names), CommandWriter(len(arm.names)))
        _, state_w, command_w = w
        out = [] if self._recorder is not None else None     # (publisher, bytes) for the bag
        pub_total = self._pub["total"]
        self._send(pub_total, state_w.render, (sec, nanosec, total), out, pub_total.get_subscription_count())

        # the five other outputs: each is rendered and written only for a reader (or the bag), and
        # with none of them read, no bag and no viewer, the split is not even computed. The count
        # is asked per sample: a reader that arrives later gets the next sample.
        readers = [pub.get_subscription_count() for pub in self._others]
        if out is None and self._sink is None and not any(readers):
            self._computed(t0)
            return True
        parts = dyn.split(q, qd, qdd)
        if not all(map(math.isfinite, sum(parts, ()))):   # cannot happen with a finite total; never publish it
            self._reject(Rejected(Reason.NON_FINITE, "torque parts overflow to inf/NaN"), self._state_source)
            self._record_outputs(out, t_ns)
            return False
        inertial, coriolis, gravity = parts.inertial, parts.coriolis, parts.gravity
        terms = self._terms
        cmd = getattr(parts, terms[0])
        for term in terms[1:]:
            cmd = [a + b for a, b in zip(cmd, getattr(parts, term))]
        error_pct = coriolis_error_list(coriolis, total)
        pub_i, pub_c, pub_g, pub_cmd, pub_e = self._others
        self._send(pub_i, state_w.render, (sec, nanosec, inertial), out, readers[0])
        self._send(pub_c, state_w.render, (sec, nanosec, coriolis), out, readers[1])
        self._send(pub_g, state_w.render, (sec, nanosec, gravity), out, readers[2])
        self._send(pub_cmd, command_w.render, (cmd,), out, readers[3])
        self._send(pub_e, state_w.render, (sec, nanosec, error_pct), out, readers[4])

        self._computed(t0)
        self._record_outputs(out, t_ns)
        if self._sink is not None:
            try:
                # a decimation check and a queue append: the sink's thread does the rest, with the
                # state the torques belong to (and with it the arm's pose in 3D, throttled)
                self._sink.log_sample(t_ns, inertial, coriolis, gravity, total, error_pct, q, qd)
            except Exception as exc:  # noqa: BLE001 - a viewer problem must not stop the torques
                self.get_logger().error(f"rerun sink failed, streaming stopped: {exc}")
                self._close_sink(f"error: {exc}")
        return True

    def _computed(self, t0: float):
        """Count a sample answered; its compute time from ``t0`` (perf_counter) goes to diagnostics."""
        st = self._stats
        st.computed += 1
        st.period_computed += 1
        dt = time.perf_counter() - t0
        st.period_time_sum += dt
        if dt > st.period_time_max:
            st.period_time_max = dt

    def _record_outputs(self, out, t_ns: int):
        if out:
            t_pub = self._now_ns()
            for pub, data in out:
                self._record(pub, data, t_pub, t_ns)

    @staticmethod
    def _send(pub, render, args, out, subscribed: int):
        """Render and publish one output to its ``subscribed`` readers (``get_subscription_count``);
        an output nobody subscribes to (and no bag takes) is not even rendered. ``out`` (a list,
        when recording) collects the bytes."""
        if not subscribed and out is None:
            return
        data = render(*args)
        if subscribed:
            pub.publish(data)
        if out is not None:
            out.append((pub, data))

    def _now_ns(self) -> int:
        # the node's clock (sim time when use_sim_time); the wall clock directly otherwise: it is cheaper
        return time.time_ns() if not self._sim_time else self.get_clock().now().nanoseconds

    # ---- rejections and diagnostics -----------------------------------------------------------
    def _reject(self, r: Rejected, topic: str):
        st = self._stats
        st.rejected[r.reason.value] += 1
        st.period_rejected += 1
        now = time.monotonic()
        last = self._last_warn.get(r.reason.value)
        if last is None or now - last >= self._warn_period:
            self._last_warn[r.reason.value] = now
            self.get_logger().warning(f"rejected {topic} message ({r.reason.value}): {r.detail} "
                                      f"[{st.rejected[r.reason.value]} so far]")

    def received_total(self) -> int:
        """Messages taken on every input so far (garbage included)."""
        return sum(self._stats.received.values()) + self._stats.rejected[Reason.MALFORMED.value]

    def diagnostic_status(self) -> DiagnosticStatus:
        st = self._stats
        span = max(time.monotonic() - st.period_start, 1e-9)
        arm = self._arm
        kv = [("model", arm.bare.name if arm else "(none)"), ("model_error", self._model_error or "none"),
              ("joint_names", ",".join(arm.names) if arm else ""), ("state_source", self._state_source),
              ("input_rate_hz", f"{st.period_inputs / span:.1f}"),
              ("output_rate_hz", f"{st.period_computed / span:.1f}"),
              ("compute_time_mean_us",
               f"{1e6 * st.period_time_sum / st.period_computed:.1f}" if st.period_computed else "n/a"),
              ("compute_time_max_us", f"{1e6 * st.period_time_max:.1f}" if st.period_computed else "n/a"),
              ("computed_total", str(st.computed)),
              ("acceleration_not_estimated", str(st.not_estimated)),
              ("clock_reset", str(st.clock_resets)),
              ("rejected_total", str(sum(st.rejected.values())))]
        kv += [(f"rejected.{k}", str(v)) for k, v in st.rejected.items()]
        kv += [(f"received.{k}", str(v)) for k, v in st.received.items()]
        kv += [("model_from", self._model_from or "(none)"), ("payload_model", self._payload_model)]
        if arm is not None and arm.payload is not None and arm.payload[0] > 0:
            mass, com, inertia, frame = arm.payload
            kv += [("payload_mass_kg", repr(mass)), ("payload_com_m", " ".join(repr(float(c)) for c in com)),
                   ("payload_inertia_kgm2", " ".join(repr(float(inertia[i, j]))
                                                     for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)))),
                   ("payload_frame", frame)]
        else:
            kv += [("payload_mass_kg", "0.0"), ("payload_frame", "")]
        kv.append(("payload_from", self._payload_from or "(none)"))
        kv += [("command_terms", ",".join(self._terms)), ("kernels", arm.dynamics.status if arm else "(no model)"),
               ("recorder", self._recorder_status),
               ("rerun", self._sink.status if self._sink is not None else self._sink_status)]

        if arm is None:
            level, message = DiagnosticStatus.ERROR, "no model: " + (self._model_error or "waiting for robot_description")
        elif self._recorder_status.startswith("error") or self._model_error:
            level, message = DiagnosticStatus.WARN, self._model_error or f"recorder {self._recorder_status}"
        elif self._sink is not None and self._sink.lost:
            level, message = DiagnosticStatus.WARN, "rerun viewer lost (reconnecting)"
        elif st.period_rejected:
            level, message = DiagnosticStatus.WARN, f"{st.period_rejected} message(s) rejected"
        elif st.period_inputs == 0:
            level, message = DiagnosticStatus.OK, f"no input on {self._state_source}"
        else:
            level, message = DiagnosticStatus.OK, "computing"
        return DiagnosticStatus(level=level, name=f"{self.get_fully_qualified_name()}: inverse dynamics",
                                message=message, hardware_id=arm.bare.name if arm else "",
                                values=[KeyValue(key=k, value=v) for k, v in kv])

    def _publish_diagnostics(self):
        rec = self._recorder
        if rec is not None and not getattr(rec, "ok", True) and not self._recorder_status.startswith("error"):
            self._recorder_status = f"error: {rec.error}"
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [self.diagnostic_status()]
        self._stats.new_period()
        self._pub_diag.publish(msg)
        if self._recorder is not None:
            t = stamp_ns(msg.header.stamp)
            self._record(self._pub_diag, msg, t, t)

    # ---- recording and Rerun hooks (modules written alongside; the node runs without them) ------
    def _start_recorder(self, bag_dir: str):
        try:
            from ledyn_ros.ros.recording import BagRecorder
            rec = BagRecorder(bag_dir, prefix=NODE_NAME, logger=self.get_logger())
            if not rec.ok:                   # an unwritable bag_dir: said once, the node computes on
                raise OSError(rec.error)
            arm = self._arm
            rec.add_metadata("ledyn_ros", {"model": self._model_param, "payload_model": self._payload_model,
                                           "state_source": self._state_source,
                                           "joint_names": ",".join(arm.names) if arm else ""})
            endpoints = [(self._sub_js, JointState, self._js_qos), (self._sub_ref, JointTrajectory, qos.REFERENCE),
                         (self._sub_payload, InertiaStamped, qos.PAYLOAD)]
            if self._description_sub is not None:
                endpoints.append((self._description_sub, String, qos.ROBOT_DESCRIPTION))
            endpoints += [(p, JointState, qos.OUTPUT) for p in self._pub.values()]
            endpoints += [(self._pub_command, Float64MultiArray, qos.OUTPUT),
                          (self._pub_error, JointState, qos.OUTPUT),
                          (self._pub_diag, DiagnosticArray, qos.DIAGNOSTICS)]
            for ep, msg_type, profile in endpoints:
                rec.add_topic(ep.topic_name, msg_type, profile)
        except Exception as exc:  # noqa: BLE001 - ImportError or a bad bag_dir: compute anyway
            self._recorder_status = f"error: not recording: {exc}"
            self.get_logger().error(f"recording requested but not available: {exc}")
            return
        self._recorder = rec
        self._recorder_status = f"recording to {getattr(rec, 'path', bag_dir)}"
        self.get_logger().info(self._recorder_status)

    def _record(self, endpoint, msg, log_time_ns: int, publish_time_ns: int):
        rec = self._recorder
        if rec is None:
            return
        try:
            ok = rec.write(endpoint.topic_name, msg, log_time_ns=log_time_ns, publish_time_ns=publish_time_ns)
        except Exception as exc:  # noqa: BLE001 - the contract says write never raises; be safe anyway
            ok, rec.error = False, str(exc)
        if ok is False and not getattr(rec, "ok", False) and not self._recorder_status.startswith("error"):
            self._recorder_status = f"error: {getattr(rec, 'error', 'write failed')}"
            self.get_logger().error(f"recording failed, still computing: {self._recorder_status}")

    def _start_rerun(self, target: str):
        try:
            from ledyn_ros.viz.rerun_sink import RerunSink
            arm = self._arm
            if arm is None:
                raise RuntimeError("no model yet; rerun needs the joint names at start-up")
            # the 3D pose needs the model's own joint names
            model = arm.bare if arm.names == list(arm.bare.joint_names) else None
            shared = self._cfg_rerun_id
            self._sink = RerunSink(
                target, arm.names, app_id="ledyn_ros", model=model, prismatic=list(arm.bare.prismatic),
                recording_name=f"{arm.bare.name} {self.get_fully_qualified_name()} "
                               f"{time.strftime('%Y-%m-%d %H:%M:%S')}",
                recording_id=shared or None, max_rate_hz=self._cfg_rerun_rate,
                # reference points are sparse (a sweep): draw each as a marker too
                markers=self._state_source == "reference",
                show_prefixes=("sim",) if shared else ())
        except Exception as exc:  # noqa: BLE001 - ImportError or a viewer that is not there
            self._sink_status = f"error: {exc}"
            self.get_logger().error(f"rerun requested ({target}) but not available: {exc}")
            return
        if self._sink.note:
            self.get_logger().warning(f"rerun: {self._sink.note}")
        self._sink_status = target
        self.get_logger().info(f"rerun: {self._sink.status}")

    def _close_sink(self, status: str | None = None):
        sink, self._sink = self._sink, None
        if sink is not None:
            self._sink_status = status or sink.status
            try:
                sink.close()
            except Exception as exc:  # noqa: BLE001
                self.get_logger().error(f"closing the rerun sink: {exc}")

    def close(self):
        """Close the bag and the Rerun sink (called on shutdown, after spinning stopped)."""
        rec, self._recorder = self._recorder, None
        if rec is not None:
            try:
                rec.close()
            except Exception as exc:  # noqa: BLE001
                print(f"{NODE_NAME}: closing the bag: {exc}", file=sys.stderr)
        self._close_sink()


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
