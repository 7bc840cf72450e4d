"""sim_arm's real-time loop: a pass of ~1 ms of physics (``tick``), callbacks served between passes,
catching up in bursts when woken late, slips past ``max_lag``, the diagnostics every
``status_period``. A part of :class:`ledyn_ros.ros.sim_arm_node.SimArmNode` (its attributes),
apart for size only."""
from __future__ import annotations

import time

import rclpy
from rclpy.executors import ExternalShutdownException

CATCH_UP_BURST = 5e-3       # s of physics at most stepped back to back when behind, callbacks after
DRAIN_MAX = 32              # spin_once calls at most after a catch-up burst


class RealTimeLoop:
    """run(executor, stop): see the module docstring."""

    def run(self, executor, stop):
        """Step in real time, serving callbacks in between, until SIGINT/SIGTERM (``stop``)."""
        executor.add_node(self)
        # EventsExecutor.spin_once(timeout_sec=0) in a tight loop starved the DDS side here (rclpy
        # 7.1.6: a subscriber in another process received nothing); 0.1 ms is enough to let it work.
        floor = 1e-4 if self.executor_kind == "events" else 0.0
        # sim time 0 is now: stamps (start + slipped + sim time) then follow the ROS clock
        self.start_ns = self.get_clock().now().nanoseconds - int(round(self.arm.time * 1e9))
        wall_period = self.period / self.real_time_factor
        burst = max(1, int(round(CATCH_UP_BURST / self.period)))
        next_tick = self._run_t0 = time.monotonic()
        next_status = next_tick + self.status_period
        while not stop.stopped and rclpy.ok():
            now = time.monotonic()
            if now >= next_tick:
                lag = now - next_tick
                if lag > self.max_lag:               # too far behind: don't rush the physics
                    if self.clock_mode == "wall":    # skip wall time: the stamps jump ahead with it
                        missed = int(lag / wall_period)
                        self.slip_ns += int(round(missed * self.period * 1e9))
                        next_tick += missed * wall_period
                    else:                            # the sim's own clock just runs slower
                        next_tick = now
                    self.slips += 1
                # behind (woken late: a loaded machine), up to `burst` passes back to back, then
                # callbacks: a spin_once that waits gives the core away, and on a loaded machine it
                # comes back milliseconds later — paid once per burst instead of once per pass
                try:
                    for _ in range(burst):
                        self.tick()
                        next_tick += wall_period
                        if time.monotonic() < next_tick:
                            break
                except Exception:  # noqa: BLE001 - publishing fails once SIGINT/SIGTERM shut rclpy down
                    if rclpy.ok():
                        raise
                    break
                # callbacks are served between passes: while waiting for the next one (below), or
                # right now when still behind — every input queued meanwhile (spin_once takes one)
                if time.monotonic() >= next_tick and not self._drain(executor, floor):
                    break
            elif not self._spin(executor, max(floor, min(next_tick - now, 0.01))):
                break
            if now >= next_status and rclpy.ok():
                try:
                    self.publish_status()
                except Exception:  # noqa: BLE001
                    if rclpy.ok():
                        raise
                    break
                next_status = now + self.status_period

    def _drain(self, executor, floor: float) -> bool:
        """spin_once until one takes no input (at most DRAIN_MAX): a burst of passes leaves several
        queued, and one per burst let the feed-forward go stale. False: stop."""
        for _ in range(DRAIN_MAX):
            before = self.inputs_taken()
            if not self._spin(executor, floor):
                return False
            if self.inputs_taken() == before:
                break
        return True

    @staticmethod
    def _spin(executor, timeout: float) -> bool:
        try:
            executor.spin_once(timeout_sec=timeout)
        except (KeyboardInterrupt, ExternalShutdownException):
            return False
        except Exception:  # noqa: BLE001 - rclpy raises RCLError once the context is shut down
            if rclpy.ok():
                raise
            return False
        return rclpy.ok()
