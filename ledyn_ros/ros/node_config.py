"""The inverse-dynamics node's configuration inputs: its run-time parameters, its model (a name or
path, the robot_description parameter or topic) and its payload — a mixin of
:class:`~ledyn_ros.ros.inverse_dynamics_node.InverseDynamicsNode`, which holds the session
(``self._session``) these feed. Who may send a payload or a model: ``graph.Gate``."""
from __future__ import annotations

from geometry_msgs.msg import InertiaStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.serialization import deserialize_message
from std_msgs.msg import String

from ledyn_ros.bags import topics
from ledyn_ros.dynamics import LedynError
from ledyn_ros.pipeline.arm import DESCRIPTION_MAX_BYTES, ConfigError, bounded, load_arm_model
from ledyn_ros.pipeline.reasons import Reason, Rejected
from ledyn_ros.pipeline.session import Session

from .conversions import payload_values, stamp_ns
from .params import FROM_DESCRIPTION, INVERSE_DYNAMICS, command_terms

PARAMS = INVERSE_DYNAMICS
# the parameters the session takes as they are (state_source and command_terms are resolved here)
SESSION_PARAMS = ("payload_model", "acceleration_cutoff_hz", "acceleration_max_dt", "stamp_future_limit",
                  "clock_reset_step", "clock_reset_after", "velocity_limit_factor", "position_limit_margin",
                  "joint_states_max_skew")
MODEL_ERRORS = (LedynError, ImportError, OSError, ConfigError)


class ConfigInputs:
    """Parameters, model and payload of the node (a mixin: ``self`` is the node)."""

    # ---- parameters -------------------------------------------------------------------------
    def _check_parameters(self, params) -> SetParametersResult:
        """Refuse a bad run-time value with a reason (type, range and read-only are rclpy's checks)."""
        self._staged_model = None
        refused = PARAMS.refuse(params)
        if refused is not None:
            return refused
        arm = self._session.arm
        for p in params:
            if p.name == "payload_model" and arm is not None and arm.payload is not None:
                try:
                    arm.with_payload(arm.payload, p.value)
                except Rejected as r:
                    return SetParametersResult(successful=False, reason=f"payload_model {p.value!r} cannot "
                                                                        f"carry the current payload: {r.detail}")
            if p.name == "robot_description" and p.value and self._model_param == FROM_DESCRIPTION:
                try:
                    loaded = self._load(p.value, True)
                    Session(self._session.config).set_model(*loaded)       # joint_names fit it?
                except MODEL_ERRORS as exc:
                    detail = bounded(str(exc))
                    self._model_failed(f"robot_description parameter: {detail}")
                    return SetParametersResult(successful=False, reason=f"robot_description: {detail}")
                self._staged_model = loaded
        return SetParametersResult(successful=True)

    def _warn_inertial_feedback(self):
        c = self._session.config
        if c.state_source == topics.JOINT_STATES and "inertial" in c.command_terms:
            self.get_logger().warning(
                "~/effort_command includes the inertial part D(q)q̈ with q̈ differenced from the measured "
                "joint_states: sent to the arm measured, this feeds its own acceleration back into it "
                "(tracking degrades, or the arm diverges). Feed-forward from the reference (state_source:=reference), or "
                "leave command_terms empty (coriolis + gravity with joint_states).")

    def _apply_parameters(self, params):
        s = self._session
        for p in params:
            if p.name in SESSION_PARAMS:
                s.configure(**{p.name: p.value})
            elif p.name in ("state_source", "command_terms"):
                if p.name == "command_terms":
                    self._terms_given = tuple(p.value)
                source = p.value if p.name == "state_source" else s.config.state_source
                s.configure(state_source=source, command_terms=command_terms(source, self._terms_given))
                self.joint_states_subscription()
                self._warn_inertial_feedback()
            elif p.name == "warn_period":
                self._warn_period = float(p.value)
            elif p.name == "robot_description" and self._staged_model is not None:
                self._set_model(self._staged_model, "robot_description parameter")
                self._staged_model = None
            self.get_logger().info(f"parameter {p.name} set to {p.value!r}")

    # ---- model and payload --------------------------------------------------------------------
    def _load(self, source, description: bool = False) -> tuple:
        loaded = load_arm_model(source, self._urdf_options, description)
        for note in loaded[0].warnings:
            self.get_logger().warning(f"model '{loaded[0].name}': {bounded(note)}")
        return loaded

    def _set_model(self, loaded, origin: str):
        """Take ``loaded`` (model, tree or None) as the model (raises ConfigError on joint_names
        that do not fit it)."""
        refused = self._session.set_model(*loaded)
        if refused is not None:
            self._rejected(refused, "payload")
        arm = self._session.arm
        self._model_from, self._model_error = origin, ""
        held = f"; held off the chain: {', '.join(arm.held.joint_names)}" if arm.held is not None else ""
        self.get_logger().info(f"model '{arm.bare.name}' ({arm.bare.n} joints: {', '.join(arm.names)}) from "
                               f"{origin}; payload frames {', '.join(arm.frames)}{held}")

    def _model_failed(self, message: str):
        self._model_error = bounded(message)
        self._session.refuse(Rejected(Reason.BAD_MODEL, self._model_error))
        self.get_logger().error(f"model not loaded, keeping the previous one: {self._model_error}")

    @staticmethod
    def _deserialize(data: bytes, msg_type):
        """A message of ``msg_type`` from a raw subscription's bytes, or a Rejected (malformed, not
        counted yet) for bytes that are none. Such bytes are never recorded."""
        try:
            return deserialize_message(data, msg_type)
        except Exception as exc:  # noqa: BLE001 - whatever the C layer raises for bad bytes
            return Rejected(Reason.MALFORMED, f"{len(data)} bytes that are no {msg_type.__name__}: "
                                              f"{bounded(str(exc), 200)}")

    def _on_robot_description(self, data: bytes):
        t_rx = self._now_ns()
        self._session.stats.received[FROM_DESCRIPTION] += 1
        if len(data) > DESCRIPTION_MAX_BYTES + 64:      # not even decoded (nor recorded)
            self._model_failed(f"robot_description topic: {len(data)} bytes is more than the "
                               f"{DESCRIPTION_MAX_BYTES} accepted")
            return
        msg = self._deserialize(data, String)
        if msg.__class__ is Rejected:
            self._rejected(self._session.refuse(msg), FROM_DESCRIPTION)
            return
        self._record(self._description_sub.topic_name, msg, t_rx, t_rx)
        if not self.get_parameter("robot_description").value:   # the parameter, when set, wins
            self._gates[FROM_DESCRIPTION].offer(msg)

    def _take_description(self, msg, sender: str):
        try:
            self._set_model(self._load(msg.data, True), f"robot_description topic (from {sender})")
        except MODEL_ERRORS as exc:
            self._model_failed(f"robot_description topic: {exc}")

    def _refuse_gated(self, msg, r: Rejected):
        self._rejected(self._session.refuse(r), "payload" if isinstance(msg, InertiaStamped) else FROM_DESCRIPTION)

    def _on_payload(self, data: bytes):
        self._session.stats.received["payload"] += 1
        msg = self._deserialize(data, InertiaStamped)
        if msg.__class__ is Rejected:
            self._rejected(self._session.refuse(msg), "payload")
        else:
            self._gates["payload"].offer(msg)

    def _take_payload(self, msg, sender: str):
        """An authorised payload: recorded now (a bag holds the payloads in the order they took
        effect, unauthorised ones not at all), then taken by the session."""
        self._record(self._sub_payload.topic_name, msg, self._now_ns(), max(stamp_ns(msg.header.stamp), 0))
        mass, com, inertia, frame = payload_values(msg)
        r = self._session.set_payload(mass, com, inertia, frame)
        if r is not None:
            self._rejected(r, "payload")
            return
        self._payload_from = sender
        self.get_logger().info(f"payload {mass} kg at {list(com)} in {frame} "
                               f"({self._session.config.payload_model}) from {sender}")
