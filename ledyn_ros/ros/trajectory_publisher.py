"""trajectory_publisher: a smooth reference for the sim arm and the node.

    trajectory_publisher --ros-args -p model:=puma560 -p speed_scale:=2.0 -p rate:=200.0

Publishes ``reference`` (trajectory_msgs/JointTrajectory) at ``rate``: one point with the positions,
velocities and accelerations of per-joint sinusoids about a home posture (``ledyn_ros.sim.trajectory``,
within the joint limits, prismatic joints in metres), stamped with the time it describes
(time_from_start 0). ``speed_scale`` can be changed while running (``ros2 param set``): the phase stays
continuous, so a run can sweep from slow to fast. ``duration`` > 0 ends the run after that long.
With ``excitation_file`` (issue 24, item 6) it publishes that Fourier excitation instead
(``sim.trajectory.ExcitationTrajectory``: ``FourierTrajectory.at`` of the file's coefficients, in
model order), for identification (doc/identify.md).

The clock drives it (issue 27): with ``use_sim_time`` a point goes out on the first ``/clock`` tick at
or after each 1/``rate`` of sim time (a jump callback of the node's clock: no loop of its own, no
subscription beside rclpy's time source), so a sim running slower than real time gets its reference
at ``rate`` Hz of its own time, never a point per wall tick on a clock that stood still; on the
wall clock a steady timer. Both under the EventsExecutor, the message written as CDR bytes
(``cdr.ReferenceWriter``). The SingleThreadedExecutor's ``spin_once`` loop took ~half a core.
"""
from __future__ import annotations

import sys

import numpy as np
import rclpy
from rcl_interfaces.msg import SetParametersResult
from rclpy.clock import Clock, ClockType, JumpThreshold
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from trajectory_msgs.msg import JointTrajectory

from ledyn_ros.dynamics import LedynError, load_model
from ledyn_ros.sim.trajectory import ExcitationError, ExcitationTrajectory, SinusoidTrajectory

from . import qos
from .cdr import ReferenceWriter
from .params import TRAJECTORY_PUBLISHER
from .runtime import StartupError, make_executor, run_node

NODE_NAME = "trajectory_publisher"
PARAMS = TRAJECTORY_PUBLISHER
VECTOR_PARAMS = ("home", "amplitude", "frequency", "phase")


class TrajectoryPublisher(Node):
    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        p = PARAMS.declare(self)
        try:
            self.robot = load_model(p["model"])
        except LedynError as exc:
            raise StartupError(f"parameter 'model': {exc}") from None
        vec = {name: p[name][0] if len(p[name]) == 1 else p[name] for name in VECTOR_PARAMS if p[name]}
        self.excitation = p["excitation_file"]
        try:
            if self.excitation:
                self.traj = ExcitationTrajectory.from_file(self.robot, self.excitation)
            else:
                self.traj = SinusoidTrajectory(self.robot, speed_scale=p["speed_scale"],
                                               ramp_time=p["ramp_time"], **vec)
        except ExcitationError as exc:
            raise StartupError(f"parameter 'excitation_file': {exc}") from None
        except ValueError as exc:
            raise StartupError(f"parameter: {exc}") from None
        self.rate = float(p["rate"])
        self.duration = float(p["duration"])
        self.pub = self.create_publisher(JointTrajectory, "reference", qos.REFERENCE)
        self.writer = ReferenceWriter(self.robot.joint_names)
        self.t0_ns = None             # the first stamp published (the clock may not run yet: use_sim_time)
        self.last_ns = 0
        self.next_ns = 0              # with use_sim_time: the first clock time the next point is due at
        self.period_ns = max(1, int(round(1e9 / self.rate)))
        self.published = 0
        self.done = False             # ``duration`` reached
        self.sim_time = bool(self.get_parameter("use_sim_time").value)
        self._jump = self._timer = None
        self.add_on_set_parameters_callback(self._on_set)
        if self.excitation:
            self.get_logger().info(
                f"{self.robot.name}: excitation {self.excitation}: period {self.traj.period} s, "
                f"{self.traj.fourier.harmonics} harmonics, peak velocity "
                f"{np.round(self.traj.peak_velocity(), 3).tolist()}, {self.rate} Hz")
            return
        self.get_logger().info(
            f"{self.robot.name}: home {np.round(self.traj.home, 4).tolist()}, amplitude "
            f"{np.round(self.traj.amplitude, 4).tolist()}, speed scale {self.traj.speed_scale}, peak "
            f"velocity {np.round(self.traj.peak_velocity(), 3).tolist()}, {self.rate} Hz")

    def _on_set(self, params):
        refused = PARAMS.refuse(params)
        if refused is not None:
            return refused
        for p in params:
            if p.name == "speed_scale" and self.excitation:
                return SetParametersResult(successful=False, reason="speed_scale does not apply to an "
                                           "excitation_file trajectory (its limits were optimised at its own speed)")
            if p.name == "speed_scale":
                v = p.value
                self.traj.set_speed_scale(float(v), self.elapsed())
                self.get_logger().info(f"speed scale {v}: peak velocity "
                                       f"{np.round(self.traj.peak_velocity(), 3).tolist()}")
        return SetParametersResult(successful=True)

    def elapsed(self, now_ns: int | None = None) -> float:
        if self.t0_ns is None:
            return 0.0
        now_ns = self.get_clock().now().nanoseconds if now_ns is None else now_ns
        return (now_ns - self.t0_ns) * 1e-9

    def publish_now(self) -> float | None:
        """Publish the reference for now; None (nothing published) while the clock stands still:
        with use_sim_time before the first /clock, or when it has not moved since the last one."""
        now_ns = self.get_clock().now().nanoseconds
        if now_ns <= self.last_ns:
            return None
        if self.t0_ns is None:
            self.t0_ns = now_ns       # the fade-in starts with the first point published
        self.last_ns = now_ns
        t = self.elapsed(now_ns)
        q, qd, qdd = self.traj.sample(t)
        sec, nanosec = divmod(now_ns, 1_000_000_000)
        self.pub.publish(self.writer.render(sec, nanosec, q, qd, qdd))
        self.published += 1
        if self.duration and t >= self.duration:
            self.done = True
        return t

    def _on_tick(self, *_):
        """A timer tick (wall clock) or a clock update (use_sim_time): publish when a point is due."""
        if self.done:
            return
        if self.sim_time:
            now_ns = self.get_clock().now().nanoseconds
            if now_ns < self.next_ns:
                return
        try:
            t = self.publish_now()
        except Exception:  # noqa: BLE001 - publishing fails once the context shuts down
            if rclpy.ok():
                raise
            return
        if t is not None and self.sim_time:
            # the next point one period of sim time on (from the grid; a clock that leapt ahead
            # restarts it: no burst of points for the time it skipped)
            self.next_ns += self.period_ns
            if self.next_ns <= self.last_ns:
                self.next_ns = self.last_ns + self.period_ns

    def start(self):
        """Start publishing: on the node's clock's jumps (use_sim_time) or a steady timer."""
        if self.sim_time:
            self._jump = self.get_clock().create_jump_callback(
                JumpThreshold(min_forward=Duration(nanoseconds=1), min_backward=None, on_clock_change=False),
                post_callback=self._on_tick)
        else:
            self._timer = self.create_timer(1.0 / self.rate, self._on_tick,
                                            clock=Clock(clock_type=ClockType.STEADY_TIME))
            self._on_tick()

    def run(self, executor, stop):
        executor.add_node(self)
        self.start()
        # spin_once in a loop: EventsExecutor.spin() dispatches nothing here (rclpy 7.1.6)
        while not stop.stopped and not self.done and rclpy.ok():
            try:
                executor.spin_once(timeout_sec=0.1)
            except (KeyboardInterrupt, ExternalShutdownException):
                break
            except Exception:  # noqa: BLE001
                if rclpy.ok():
                    raise
                break

    def close(self):
        if self._jump is not None:
            self._jump.unregister()
            self._jump = None


def main(argv=None) -> int:
    return run_node(NODE_NAME, TrajectoryPublisher,
                    lambda node, stop: node.run(make_executor("events"), stop), argv)


if __name__ == "__main__":
    sys.exit(main())
