"""sim_arm: a MuJoCo simulation of an arm from config/, next to the inverse-dynamics node.

    sim_arm --ros-args -p model:=puma560 -r effort_command:=/inverse_dynamics/effort_command

MuJoCo's model is built from the URDF export (``ledyn_ros.sim``), so the motion is computed by an
independent library. The arm follows ``reference`` (trajectory_msgs/JointTrajectory, first point)
with a PD loop plus the feed-forward heard on ``effort_command`` (std_msgs/Float64MultiArray in
model joint order, dropped when older than ``feedforward_timeout``), carries a payload of its own —
never the node's ``payload`` topic, so that the node can be told the truth, something else, or
nothing (issue 25): the parameters ``payload_mass``/``payload_com``/``payload_inertia`` (last link's
frame), from the start or at the sim times ``payload_at`` (a pick-up, and a put-down), and whatever
``~/payload`` (geometry_msgs/InertiaStamped in the last link's frame, reliable + transient-local)
says meanwhile. Derived gains: with the parameters' payload, those of the arm carrying it, kept
through its timed changes; a ``~/payload`` message re-derives them for what it says. It publishes, at
``publish_rate`` in real time:

- ``joint_states`` (sensor_msgs/JointState: position, velocity, effort = the applied joint force),
- ``~/tracking_error`` (JointState: position = q_ref − q, velocity = q̇_ref − q̇, effort = the
  feed-forward in use), same stamps,
- ``/diagnostics``: achieved publish rate, real-time factor, step cost, slips, rejected commands by
  reason, payload, gains.

Stamps are the sim's clock mapped onto the ROS clock: start time + slipped time + sim time. When
the machine cannot keep up, the sim catches up by stepping faster for up to ``max_lag`` and beyond
that slips (skips wall time, counted); it never changes its physics step. With ``clock:=sim`` the
stamps are start time + sim time, never slip, and go out on ``clock`` too (every 1/``clock_rate`` of
sim time): on a loaded machine the sim then runs slower than real time and everything stamped from
it stays consistent. The outputs are CDR bytes written into templates (``cdr.JointStateWriter``,
``cdr.ClockWriter``), each sent only while a reader is matched; woken late, the loop steps up to
CATCH_UP_BURST of physics back to back before serving callbacks again (issue 27).
doc/sim.md lists every parameter (from ``params.SIM_ARM``).
"""
from __future__ import annotations

import math
import sys
import time
from collections import Counter

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import InertiaStamped
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from ledyn_ros.dynamics import LedynError, load_model
from ledyn_ros.dynamics.urdf_export import hand_frame_name
from ledyn_ros.sim import CommandRejected, SimArm, build_sim_model, default_home
from ledyn_ros.sim.mjmodel import SimModelError, payload_from_values

from . import qos
from .cdr import ClockWriter, JointStateWriter
from .conversions import stamp_ns
from .params import SIM_ARM
from .runtime import StartupError, make_executor, run_node
from .sim_loop import CATCH_UP_BURST, DRAIN_MAX, RealTimeLoop  # noqa: F401 - the loop's constants
from .sim_status import SLOW_FOR_S, SLOW_RTF, SimStatus  # noqa: F401 - the watch's constants

NODE_NAME = "sim_arm"
LOOP_PERIOD = 1e-3          # s of physics per pass of the real-time loop
PARAMS = SIM_ARM


def _vector(name, value, n):
    """A one-or-per-joint parameter (floats, checked by the spec) as n numbers; None if unset or empty."""
    if not value:
        return None
    a = np.full(n, value[0]) if len(value) == 1 else np.asarray(value, dtype=float)
    if a.shape != (n,):
        raise StartupError(f"parameter '{name}': needs 1 or {n} numbers, got {value}")
    return a


def _payload_events(p) -> list:
    """The sim's own payload from its parameters as timed changes [(sim time s, mass, com, inertia)]:
    carried from 0, or picked up at payload_at[0] (and put down at payload_at[1])."""
    mass = float(p["payload_mass"])
    com = tuple(p["payload_com"]) if p["payload_com"] else (0.0, 0.0, 0.0)
    inertia = None
    if p["payload_inertia"]:
        xx, yy, zz, xy, xz, yz = p["payload_inertia"]
        inertia = ((xx, xy, xz), (xy, yy, yz), (xz, yz, zz))
    if mass <= 0.0:
        if p["payload_at"]:
            raise StartupError("parameter 'payload_at': a timed change needs payload_mass > 0")
        return []
    at = p["payload_at"] or [0.0]
    try:
        payload_from_values(mass, com, inertia)
    except SimModelError as exc:
        raise StartupError(f"parameter 'payload_inertia'/'payload_com': {exc}") from None
    events = [(at[0], mass, com, inertia)]
    if len(at) == 2:
        events.append((at[1], 0.0, (0.0, 0.0, 0.0), None))
    return events


class SimArmNode(SimStatus, RealTimeLoop, Node):
    """See the module docstring; its loop is in ``sim_loop``, its diagnostics in ``sim_status``."""

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        p = PARAMS.declare(self)
        try:
            robot = load_model(p["model"])
        except LedynError as exc:
            raise StartupError(f"parameter 'model': {exc}") from None
        n = robot.n
        self.robot = robot
        extras = {}
        for name in ("damping", "armature", "frictionloss"):
            extras[name] = _vector(name, p[name], n)      # unset: the model's <dynamics> (None)
        try:
            sim = build_sim_model(robot, timestep=p["timestep"], integrator=p["integrator"],
                                  joint_limits=bool(p["joint_limits"]), **extras)
        except SimModelError as exc:
            raise StartupError(f"parameter 'timestep'/'integrator'/'model': {exc}") from None
        for note in sim.notes:
            self.get_logger().warning(f"MuJoCo model: {note}")
        q0 = _vector("initial_positions", p["initial_positions"], n)
        q0 = default_home(robot) if q0 is None else q0
        kp, kd = _vector("kp", p["kp"], n), _vector("kd", p["kd"], n)
        max_effort = _vector("max_effort", p["max_effort"], n)
        try:
            self.arm = SimArm(sim, kp=kp, kd=kd, bandwidth=p["pd_bandwidth"],
                              damping_ratio=p["pd_damping_ratio"], ff_timeout=p["feedforward_timeout"],
                              max_effort=np.inf if max_effort is None else max_effort,
                              extrapolate_max=p["reference_extrapolation"], q0=q0)
        except ValueError as exc:
            raise StartupError(str(exc)) from None
        self.q0 = q0
        self.payload_events = _payload_events(p)      # [(sim time, mass, com, inertia)], in time order
        self.names = list(robot.joint_names)
        self.frames = (robot.links[-1].name, hand_frame_name(robot))
        # the loop: ~1 ms of physics per pass (callbacks are served between passes), a state
        # published every `pub_every` passes
        # (one publish period when that is shorter: a pass publishes at most one state)
        loop = min(LOOP_PERIOD, 1.0 / p["publish_rate"])
        self.steps_per_loop = max(1, int(round(loop / p["timestep"])))
        self.period = self.steps_per_loop * p["timestep"]
        self.pub_every = max(1, int(round(1.0 / (p["publish_rate"] * self.period))))
        self.pub_period = self.pub_every * self.period
        # /clock (clock:=sim) every `clock_every` passes: its readers pay per tick (issue 27)
        self.clock_every = max(1, int(round(1.0 / (p["clock_rate"] * self.period))))
        self._loops = 0
        self.max_lag = float(p["max_lag"])
        self.clock_mode = p["clock"]
        self.real_time_factor = float(p["real_time_factor"])
        self.status_period = float(p["status_period"])
        self.warn_period = float(p["warn_period"])
        self.executor_kind = p["executor"]
        self.start_ns = self.get_clock().now().nanoseconds
        self.slip_ns = 0
        self._last_warn: dict[str, float] = {}
        self.rejected = Counter()
        self.received = Counter()
        self.payload_changes = 0          # payload_at's changes made so far
        if self.payload_events:
            # derived gains: those of the arm carrying the parameters' payload, kept whatever it
            # carries at payload_at's times (picked up, put down): runs that differ only in what the node
            # is told (told, estimated, nothing) then run at the same gains; the bare arm's would
            # not hold the payload (PUMA 560 joint 5: 0.41 N·m/rad, 1.5 kg at 10 cm pulls 1.47 N·m/rad)
            _, mass, com, inertia = self.payload_events[0]
            self.arm.set_payload(mass, com, inertia)
            if self.payload_events[0][0] > 0.0:
                self.arm.set_payload(0.0, rederive_gains=False)
        while self.payload_events and self.payload_events[0][0] <= 0.0:
            self._apply_payload_event()               # carried from the start
        self._inputs = 0                 # messages taken, all inputs (the catch-up drains them)
        # in one process with its readers (ledyn_live --one-process): their inputs counted with the sim's
        # (the catch-up drains them too), and the clock handed to their time sources directly
        self.input_counts: list = []     # callables: messages taken by the other nodes of the executor
        self.clock_feeds: list = []      # callables (sec, nanosec): each clock tick, after its publish
        self.published = 0
        self.slips = 0
        self.divergences = 0
        self.achieved_rate = 0.0
        self._period = dict(t=time.monotonic(), pubs=0, sim=0.0, step_sum=0.0, step_max=0.0)
        self._run_t0 = self._period["t"]
        self._periods, self._slow_s, self._slow_sum, self._warned_slow = 0, 0.0, 0.0, False

        # the 1 kHz outputs go out as CDR bytes patched into templates (cdr.py): rclpy's message
        # objects cost the sim ~2/3 of its CPU in Publisher.publish (benchmarks/results/profiles/)
        self._js_writer = JointStateWriter(self.names)
        self._clock_writer = ClockWriter()
        self._err = dict(sq=0.0, n=0, max=0.0, joint=0.0, states=0)   # q_ref − q of the states published this period
        self.pub_js = self.create_publisher(JointState, "joint_states", qos.OUTPUT)
        self.pub_err = self.create_publisher(JointState, "~/tracking_error", qos.OUTPUT)
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", qos.DIAGNOSTICS)
        self.pub_clock = self._Clock = None
        if self.clock_mode == "sim":
            from rosgraph_msgs.msg import Clock       # only needed here
            self._Clock = Clock
            self.pub_clock = self.create_publisher(Clock, "clock", qos.OUTPUT)
        self.create_subscription(Float64MultiArray, "effort_command", self._on_effort, qos.OUTPUT)
        self.create_subscription(JointTrajectory, "reference", self._on_reference, qos.REFERENCE)
        # the sim's own payload topic (never the node's `payload`: issue 25)
        self.create_subscription(InertiaStamped, "~/payload", self._on_payload, qos.PAYLOAD)

        self.sink = None
        if p["rerun"]:
            try:
                from ledyn_ros.viz.rerun_sink import RerunSink
                self.sink = RerunSink(p["rerun"], self.names, app_id="ledyn_ros", model=robot,
                                      recording_name=f"{robot.name} {self.get_fully_qualified_name()} "
                                                     f"{time.strftime('%Y-%m-%d %H:%M:%S')}",
                                      recording_id=p["rerun_recording_id"].strip() or None,
                                      max_rate_hz=p["rerun_max_rate"])
            except Exception as exc:  # noqa: BLE001 - ImportError, a bad target, no viewer
                self.get_logger().error(f"rerun '{p['rerun']}' not available, running without it: {exc}")
        self.get_logger().info(
            f"{robot.name}: {n} joints, MuJoCo {p['integrator']} dt={p['timestep']} s, publishing every "
            f"{self.pub_every * self.steps_per_loop} step(s) ({1.0 / self.pub_period:.1f} Hz)"
            + (f", clock every {self.clock_every * self.steps_per_loop} step(s) "
               f"({1.0 / (self.clock_every * self.period):.1f} Hz)" if self.clock_mode == "sim" else "")
            + f", kp={np.round(self.arm.kp, 4).tolist()}, "
            f"kd={np.round(self.arm.kd, 4).tolist()}")

    # ---- clocks ---------------------------------------------------------------------------
    def sim_to_ns(self, t: float) -> int:
        return self.start_ns + self.slip_ns + int(round(t * 1e9))

    def ns_to_sim(self, ns: int) -> float:
        return (ns - self.start_ns - self.slip_ns) * 1e-9

    # ---- inputs ---------------------------------------------------------------------------
    def inputs_taken(self) -> int:
        """Messages taken so far by this node and by the ``input_counts`` of the others in its executor."""
        return self._inputs + sum(count() for count in self.input_counts)

    def _reject(self, reason: str, detail: str):
        self.rejected[reason] += 1
        now = time.monotonic()
        if now - self._last_warn.get(reason, -math.inf) >= self.warn_period:
            self._last_warn[reason] = now
            self.get_logger().warning(f"rejected ({reason}, {self.rejected[reason]} so far): {detail}")

    def _on_effort(self, msg):
        self._inputs += 1
        self.received["effort_command"] += 1
        try:
            self.arm.set_feedforward(msg.data)
        except CommandRejected as exc:
            self._reject(exc.reason, str(exc))

    def _on_reference(self, msg):
        self._inputs += 1
        self.received["reference"] += 1
        if not msg.points:
            self._reject("reference_empty", "trajectory has no points")
            return
        pt = msg.points[0]
        ns = stamp_ns(msg.header.stamp)
        t = self.arm.time if ns == 0 else self.ns_to_sim(ns)
        try:
            self.arm.set_reference(list(msg.joint_names), pt.positions, pt.velocities, pt.accelerations, t)
        except CommandRejected as exc:
            self._reject(exc.reason, str(exc))

    def _on_payload(self, msg):
        self._inputs += 1
        self.received["payload"] += 1
        if msg.header.frame_id not in self.frames:
            self._reject("payload_frame", f"frame_id '{msg.header.frame_id}' is not the last link's "
                                          f"frame {list(self.frames)}")
            return
        i = msg.inertia
        inertia = [[i.ixx, i.ixy, i.ixz], [i.ixy, i.iyy, i.iyz], [i.ixz, i.iyz, i.izz]]
        try:
            self.arm.set_payload(i.m, (i.com.x, i.com.y, i.com.z), inertia)   # derived gains follow it
        except CommandRejected as exc:
            self._reject("payload", str(exc))
            return
        self.get_logger().info(f"payload {i.m} kg at ({i.com.x}, {i.com.y}, {i.com.z}) on the hand "
                               f"(~/payload, sim time {self.arm.time:.3f} s); kp now "
                               f"{np.round(self.arm.kp, 4).tolist()}")

    def _apply_payload_event(self):
        t, mass, com, inertia = self.payload_events.pop(0)
        self.arm.set_payload(mass, com, inertia, rederive_gains=False)   # checked at start-up
        self.payload_changes += 1
        self.get_logger().info(
            (f"picked up {mass} kg at {tuple(com)}" if mass > 0 else "put the payload down")
            + f" (payload_at, sim time {self.arm.time:.3f} s)")

    # ---- the loop -------------------------------------------------------------------------
    def tick(self):
        while self.payload_events and self.arm.time >= self.payload_events[0][0] - 1e-9:
            self._apply_payload_event()           # a pick-up or put-down at its sim time
        t0 = time.perf_counter()
        try:
            self.arm.step(self.steps_per_loop)
        except FloatingPointError as exc:
            self.divergences += 1
            self.get_logger().error(f"{exc}; resetting the arm to its start posture")
            self.arm.reset(self.q0)
        dt_step = time.perf_counter() - t0
        pr = self._period
        pr["sim"] += self.period
        pr["loops"] = pr.get("loops", 0) + 1
        pr["step_sum"] += dt_step
        pr["step_max"] = max(pr["step_max"], dt_step)
        self._loops += 1
        if self.pub_clock is not None and self._loops % self.clock_every == 0:
            # first: a use_sim_time reader then stamps what it makes of this pass's state with its time
            sec, nanosec = divmod(self.sim_to_ns(self.arm.time), 1_000_000_000)
            self.pub_clock.publish(self._clock_writer.render(sec, nanosec))
            for feed in self.clock_feeds:
                feed(sec, nanosec)
        if self._loops % self.pub_every:
            return
        self.publish_state()
        pr["pubs"] += 1

    def publish_state(self):
        arm = self.arm
        t_ns = self.sim_to_ns(arm.time)
        sec, nanosec = divmod(t_ns, 1_000_000_000)
        q, qd = arm.state()
        w = self._js_writer
        if self.pub_js.get_subscription_count():      # as DDS would: nobody matched, nothing sent
            self.pub_js.publish(w.render(sec, nanosec, q, qd, arm.applied))
        e, ed = arm.tracking_error((q, qd))
        if self.pub_err.get_subscription_count():     # rendered only for a reader (ros2 topic echo, a bag)
            self.pub_err.publish(w.render(sec, nanosec, e, ed, arm.feedforward_at(arm.time)))
        err = self._err
        err["sq"] += float(e @ e)
        err["n"] += e.size
        err["joint"] = err["joint"] + e * e
        err["states"] += 1
        m = float(np.abs(e).max()) if e.size else 0.0
        if m > err["max"]:
            err["max"] = m
        self.published += 1
        if self.sink is not None:
            try:
                self.sink.log_joint_state(t_ns, q, qd, effort=arm.applied, prefix="sim")
            except Exception as exc:  # noqa: BLE001
                self.get_logger().error(f"rerun logging failed, turning it off: {exc}")
                self._close_sink()

    def _close_sink(self):
        sink, self.sink = self.sink, None
        if sink is not None:
            try:
                sink.close()
            except Exception as exc:  # noqa: BLE001
                print(f"{NODE_NAME}: closing the rerun sink: {exc}", file=sys.stderr)

    def close(self):
        self._close_sink()
        print(f"{NODE_NAME}: published {self.published} states over {self.arm.time:.3f} s of sim time, "
              f"{self.slips} slip(s), rejected {dict(self.rejected)}", file=sys.stderr)


def main(argv=None) -> int:
    return run_node(NODE_NAME, SimArmNode, lambda node, stop: node.run(make_executor(node.executor_kind), stop),
                    argv)


if __name__ == "__main__":
    sys.exit(main())
