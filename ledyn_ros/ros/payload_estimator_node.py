"""The payload estimator node: joint_states with effort in, the payload the hand carries out.

    ros2 run ledyn_ros payload_estimator --ros-args -p model:=puma560

It takes the arm model as ``inverse_dynamics`` does (``model``, ``root_link``/``tip_link``,
``robot_description``; the same loading code), reads ``joint_states`` (q, q̇ and effort, as raw CDR:
``cdr.JointStateReader``) and feeds the ROS-free estimator (``ledyn_ros.estimation.payload``:
regressor, recursive least squares with forgetting, projection to a physical body, change
detection). Once an estimate has converged it publishes ``geometry_msgs/InertiaStamped`` on
``payload`` (reliable, transient local: ``qos.PAYLOAD``) -- mass 0 for an empty hand -- and again
only on a change beyond the hysteresis; ``/diagnostics`` shows the estimate, its σ, the state
(idle / converging / holding), the residual RMS and the counts. doc/payload.md documents it and
the wiring to ``inverse_dynamics`` (``-p payload_publishers:="[payload_estimator]"``).
"""
from __future__ import annotations

import sys
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import InertiaStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from ledyn_ros.bags import topics
from ledyn_ros.bags.stamps import NS_PER_S, sec_nanosec
from ledyn_ros.dynamics import LedynError
from ledyn_ros.estimation.payload import EstimatorConfig, PayloadEstimator
from ledyn_ros.pipeline.arm import URDF_DEFAULTS, ConfigError, bounded, load_arm_model
from ledyn_ros.pipeline.reasons import Rejected

from . import qos
from .cdr import JointStateReader
from .params import FROM_DESCRIPTION, PAYLOAD_ESTIMATOR
from .runtime import StartupError, StopFlag, make_executor, run_node

NODE_NAME = "payload_estimator"
PARAMS = PAYLOAD_ESTIMATOR
PAYLOAD_TOPIC = topics.PAYLOAD
CONFIG_FIELDS = ("window", "block", "max_gap", "clock_reset_step", "forgetting_time", "min_mass", "sigma_mass",
                 "sigma_mass_rel", "sigma_com", "sigma_moment", "settle_time", "republish_mass", "republish_com",
                 "cusum_drift", "cusum_threshold", "noise_floor")


def friction_of(model):
    """The model's friction as the estimator takes it -- (q, q̇) arrays (N, n) -> (N, n) -- or None
    when the model has none: a description's ``<dynamics damping friction>`` (an identified URDF,
    doc/identify.md) read by the core as ``friction_torque(q̇)`` is taken out of the measured effort."""
    if not getattr(model, "has_friction", False):
        return None
    return lambda q, qd: model.friction_torque(qd)


def payload_message(est) -> InertiaStamped:
    """geometry_msgs/InertiaStamped of an ``Estimate`` (inertia about the COM, in its frame)."""
    msg = InertiaStamped()
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec_nanosec(est.stamp_ns)
    msg.header.frame_id = est.frame
    i = msg.inertia
    i.m = float(est.mass)
    i.com.x, i.com.y, i.com.z = (float(c) for c in est.com)
    I = est.inertia
    i.ixx, i.ixy, i.ixz = float(I[0, 0]), float(I[0, 1]), float(I[0, 2])
    i.iyy, i.iyz, i.izz = float(I[1, 1]), float(I[1, 2]), float(I[2, 2])
    return msg


def _vec(v) -> str:
    return " ".join(repr(float(x)) for x in v)


class PayloadEstimatorNode(Node):
    """See the module docstring and doc/payload.md. Raises StartupError on a bad start-up parameter."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        cfg = PARAMS.declare(self)
        self._warn_period = cfg["warn_period"]
        self._last_warn: dict[str, float] = {}
        try:
            self._config = EstimatorConfig(**{k: cfg[k] for k in CONFIG_FIELDS}).checked()
        except ValueError as exc:
            raise StartupError(f"parameter {exc}") from None
        self._frame = cfg["frame"]
        self._joint_names = list(cfg["joint_names"])
        self._urdf_options = {"root": cfg["root_link"] or None, "tip": cfg["tip_link"] or None,
                              "gravity": tuple(cfg["gravity"] or URDF_DEFAULTS["gravity"]),
                              "inertia_tolerance": cfg["inertia_tolerance"]}
        self._reader = JointStateReader()
        self._est: PayloadEstimator | None = None
        self._model_error = ""
        self._model_from = ""
        self._received = self._malformed = self._stamp_range = 0
        self._period_received = 0
        self._period_start = time.monotonic()
        self._period_rejected = 0
        self._period_cpu = 0.0

        self._pub = self.create_publisher(InertiaStamped, PAYLOAD_TOPIC, qos.PAYLOAD)
        self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", qos.DIAGNOSTICS)
        self._description_sub = None
        model_param = cfg["model"]
        if model_param == FROM_DESCRIPTION:
            if cfg["robot_description"]:
                try:
                    model = self._load(cfg["robot_description"], description=True)
                except (LedynError, ImportError, ValueError) as exc:
                    raise StartupError(f"parameter 'robot_description': {bounded(str(exc))}") from None
                self._set_model(model, "robot_description parameter")
            else:
                self._description_sub = self.create_subscription(
                    String, FROM_DESCRIPTION, self._on_robot_description, qos.ROBOT_DESCRIPTION, raw=True)
                self.get_logger().info("waiting for a URDF on the robot_description topic")
        else:
            try:
                model = self._load(model_param)
            except (LedynError, ImportError, OSError, ValueError) as exc:
                raise StartupError(f"parameter 'model': {bounded(str(exc))}") from None
            self._set_model(model, model_param)
        self._sub = self.create_subscription(JointState, topics.JOINT_STATES, self._on_joint_states,
                                             qos.joint_states(cfg["joint_states_depth"]), raw=True)
        self.add_on_set_parameters_callback(self._check_parameters)
        self._diag_timer = self.create_timer(cfg["diagnostics_period"], self._publish_diagnostics,
                                             clock=Clock(clock_type=ClockType.STEADY_TIME))
        est = self._est
        self.get_logger().info(
            f"ready: model {est.model.name if est else '(waiting for robot_description)'}, payload in "
            f"{est.frame if est else (self._frame or '(the last link frame)')}, published on "
            f"{self._pub.topic_name}")

    # ---- model -----------------------------------------------------------------------------------
    def _load(self, source, description: bool = False):
        """The model from ``model`` (a name or a path) or a robot_description, with the URDF options:
        the inverse_dynamics node's rules (``pipeline.arm.load_arm_model``); a chain's joints off it
        are held at 0."""
        try:
            model, _ = load_arm_model(source, self._urdf_options, description=description)
        except ConfigError as exc:
            raise StartupError(str(exc)) from None
        for note in model.warnings:
            self.get_logger().warning(f"model '{model.name}': {bounded(note)}")
        return model

    def _set_model(self, model, origin: str):
        try:
            est = PayloadEstimator(model, frame=self._frame or None, friction=friction_of(model),
                                   config=self._config, joint_names=self._joint_names or None)
        except ValueError as exc:          # a frame or joint names that do not fit this model
            which = "frame" if "frame" in str(exc) else "joint_names"
            raise StartupError(f"parameter '{which}': {bounded(str(exc))}") from None
        status = est.compile()
        self._est, self._model_from, self._model_error = est, origin, ""
        self.get_logger().info(f"model '{model.name}' ({model.n} joints: {', '.join(est.joint_names)}) from "
                               f"{origin}; payload frame {est.frame}; friction "
                               f"{'taken out' if est.friction else 'none in the model'}; kernels {status}")

    def _on_robot_description(self, data: bytes):
        try:
            msg = deserialize_message(data, String)
            self._set_model(self._load(msg.data, description=True), "robot_description topic")
        except (LedynError, ImportError, ValueError, StartupError) as exc:
            self._model_error = bounded(str(exc))
            self.get_logger().error(f"robot_description not taken: {self._model_error}")
        except Exception as exc:  # noqa: BLE001 - bytes that are no String
            self._model_error = bounded(f"malformed robot_description: {exc}")
            self.get_logger().error(self._model_error)

    def _check_parameters(self, params) -> SetParametersResult:
        refused = PARAMS.refuse(params)
        if refused is not None:
            return refused
        for p in params:
            if p.name == "warn_period":
                self._warn_period = float(p.value)
        return SetParametersResult(successful=True)

    # ---- joint states ----------------------------------------------------------------------------
    def _on_joint_states(self, data: bytes):
        c0 = time.thread_time()
        self._received += 1
        self._period_received += 1
        est = self._est
        try:
            msg = self._reader.read(data)
        except Rejected as r:
            self._malformed += 1
            self._refused(r.reason.value, r.detail)
            return
        if est is None:
            return
        if not 0 <= msg.nanosec < NS_PER_S:
            self._stamp_range += 1
            self._refused("stamp_range", f"header.stamp.nanosec = {msg.nanosec} is not below 10^9")
            return
        stamp = msg.stamp_ns or time.time_ns()          # receive time when the stamp is zero
        before = est.last_refusal
        out = est.feed(stamp, msg.name, msg.position, msg.velocity, msg.effort)
        if est.last_refusal is not before:
            self._refused(est.last_refusal.reason, est.last_refusal.detail)
        if out is not None:
            self._pub.publish(payload_message(out))
            what = "empty hand" if out.empty else (f"{out.mass:.4g} kg at {[round(float(c), 4) for c in out.com]} m "
                                                    f"(σ {out.sigma_mass:.2g} kg, {out.sigma_com:.2g} m)")
            self.get_logger().info(f"payload published: {what} in {out.frame}; state {est.state}")
        self._period_cpu += time.thread_time() - c0

    def _refused(self, reason: str, detail: str):
        self._period_rejected += 1
        now = time.monotonic()
        last = self._last_warn.get(reason)
        if last is None or now - last >= self._warn_period:
            self._last_warn[reason] = now
            self.get_logger().warning(f"joint_states not used ({reason}): {bounded(detail)}")

    # ---- diagnostics -----------------------------------------------------------------------------
    def counts(self) -> dict:
        """Rejections by reason (the estimator's, and what the node refuses before it)."""
        est = self._est
        out = dict(est.counts) if est is not None else {}
        out["malformed"] = out.get("malformed", 0) + self._malformed
        out["stamp_range"] = out.get("stamp_range", 0) + self._stamp_range
        return out

    def diagnostic_status(self) -> DiagnosticStatus:
        est = self._est
        span = max(time.monotonic() - self._period_start, 1e-9)
        counts = self.counts()
        kv = [("model", est.model.name if est else "(none)"), ("model_from", self._model_from or "(none)"),
              ("model_error", self._model_error or "none"), ("state", est.state if est else "(no model)")]
        if est is not None:
            e = est.estimate()
            pub = est.published_estimate
            kv += [("frame", est.frame), ("estimate_mass_kg", repr(e.mass)), ("estimate_com_m", _vec(e.com)),
                   ("sigma_mass_kg", repr(e.sigma_mass)), ("sigma_com_m", repr(e.sigma_com)),
                   ("published_mass_kg", repr(pub.mass) if pub else "(none)"),
                   ("published_com_m", _vec(pub.com) if pub else "(none)"),
                   ("published_total", str(est.published)), ("changes_detected", str(est.changes)),
                   ("last_change_stamp_ns", str(est.last_detection_ns or 0)),
                   ("residual_rms_nm", f"{est.residual_rms:.4g}"), ("used_total", str(est.used)),
                   ("clock_reset", str(est.clock_resets)), ("window_restart", str(est.window_restarts)),
                   ("friction", "model" if est.friction else "none"), ("kernels", est.status)]
        kv += [("received_total", str(self._received)), ("input_rate_hz", f"{self._period_received / span:.1f}"),
               ("cpu_fraction", f"{self._period_cpu / span:.4f}"),
               ("rejected_total", str(sum(counts.values())))]
        kv += [(f"rejected.{k}", str(v)) for k, v in counts.items()]
        if est is None:
            level = DiagnosticStatus.ERROR
            message = "no model: " + (self._model_error or "waiting for robot_description")
        elif self._period_rejected:
            level, message = DiagnosticStatus.WARN, f"{self._period_rejected} joint state(s) not used"
        elif self._period_received == 0:
            level, message = DiagnosticStatus.OK, "no input on joint_states"
        else:
            level, message = DiagnosticStatus.OK, est.state
        return DiagnosticStatus(level=level, name=f"{self.get_fully_qualified_name()}: payload estimator",
                                message=message, hardware_id=est.model.name if est else "",
                                values=[KeyValue(key=k, value=v) for k, v in kv])

    def _publish_diagnostics(self):
        msg = DiagnosticArray()
        msg.header.stamp = self.get_clock().now().to_msg()
        msg.status = [self.diagnostic_status()]
        self._period_start = time.monotonic()
        self._period_received = self._period_rejected = 0
        self._period_cpu = 0.0
        self._pub_diag.publish(msg)


def _spin(node: PayloadEstimatorNode, stop: StopFlag) -> None:
    executor = make_executor(node.get_parameter("executor").value)
    executor.add_node(node)
    while not stop.stopped and rclpy.ok():
        executor.spin_once(timeout_sec=0.1)


def main(argv=None) -> int:
    return run_node(NODE_NAME, PayloadEstimatorNode, _spin, argv)


if __name__ == "__main__":
    sys.exit(main())
