"""sim_arm's diagnostics: what the loop achieved per status period (publish rate, real-time factor,
physics time, slips, tracking error, inputs received and rejected, payload, gains) on
``/diagnostics``, and the one warning when the real-time factor stays low (issue 27). A part of
:class:`ledyn_ros.ros.sim_arm_node.SimArmNode` (its attributes), apart for size only."""
from __future__ import annotations

import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from .conversions import time_msg

SLOW_RTF = 0.95             # below this share of real_time_factor ...
SLOW_FOR_S = 5.0            # ... for this long (after the first status period), one warning says what to do


class SimStatus:
    """publish_status (called every ``status_period`` by the loop) and its real-time watch."""

    def publish_status(self):
        pr = self._period
        now = time.monotonic()
        wall = max(now - pr["t"], 1e-9)
        rate = pr["pubs"] / wall
        rtf = pr["sim"] / wall
        step_mean = pr["step_sum"] / pr["loops"] if pr.get("loops") else 0.0
        self.achieved_rate = rate
        payload = self.arm.sim.payload
        values = {
            "publish_rate_target_hz": f"{1.0 / self.pub_period:.1f}",
            "publish_rate_achieved_hz": f"{rate:.1f}",
            "real_time_factor": f"{rtf:.3f}",
            "physics_time_mean_ms": f"{step_mean * 1e3:.3f}",     # per pass of the loop (~1 ms of physics)
            "physics_time_max_ms": f"{pr['step_max'] * 1e3:.3f}",
            "slips": str(self.slips),
            "slipped_s": f"{self.slip_ns * 1e-9:.3f}",
            "divergences": str(self.divergences),
            "published": str(self.published),
            "sim_time_s": f"{self.arm.time:.3f}",
            "wall_time_s": f"{now - self._run_t0:.3f}",          # since the loop started (steady clock)
            "payload_kg": f"{payload[0] if payload else 0.0}",
            "payload_com_m": " ".join(str(float(x)) for x in (payload[1] if payload else (0.0, 0.0, 0.0))),
            "payload_changes": str(self.payload_changes),
            "payload_changes_pending": str(len(self.payload_events)),
            "feedforward_active": str(bool(np.any(self.arm.feedforward_at(self.arm.time)))),
            # q_ref − q over the joints of the states published this period (what ~/tracking_error
            # carries): a monitor reads these instead of taking that topic at the publish rate
            "tracking_error_rms_rad": f"{math.sqrt(self._err['sq'] / self._err['n']) if self._err['n'] else math.nan:.3e}",
            "tracking_error_max_rad": f"{self._err['max']:.3e}",
            "tracking_error_samples": str(self._err["n"]),
            "tracking_error_rms_per_joint_rad": " ".join(
                f"{math.sqrt(x / self._err['states']):.3e}" for x in np.atleast_1d(self._err["joint"]))
            if self._err["states"] else "nan",
            "kp": str(np.round(self.arm.kp, 6).tolist()),
            "kd": str(np.round(self.arm.kd, 6).tolist()),
        }
        for k, v in sorted(self.received.items()):
            values[f"received_{k}"] = str(v)
        for k, v in sorted(self.rejected.items()):
            values[f"rejected_{k}"] = str(v)
        st = DiagnosticStatus()
        st.name = f"{self.get_fully_qualified_name()}: simulated {self.robot.name}"
        st.hardware_id = "mujoco"
        self._watch_rtf(rtf, wall)
        slow = rtf < 0.9 * self.real_time_factor and pr["pubs"] > 0
        st.level = DiagnosticStatus.WARN if (slow or self.divergences) else DiagnosticStatus.OK
        st.message = (f"{rate:.0f} Hz of {1.0 / self.pub_period:.0f} Hz, real-time factor {rtf:.2f}"
                      + (", behind real time" if slow else ""))
        st.values = [KeyValue(key=k, value=v) for k, v in values.items()]
        arr = DiagnosticArray()
        arr.header.stamp = time_msg(self.get_clock().now().nanoseconds)
        arr.status = [st]
        self.pub_diag.publish(arr)
        self._period = dict(t=now, pubs=0, sim=0.0, step_sum=0.0, step_max=0.0)
        self._err = dict(sq=0.0, n=0, max=0.0, joint=0.0, states=0)

    def _watch_rtf(self, rtf: float, wall: float):
        """One warning, the first time the real-time factor stays below SLOW_RTF of its target for
        SLOW_FOR_S (the first status period, start-up, is left out)."""
        self._periods += 1
        if self._warned_slow or self._periods < 2:
            return
        if rtf >= SLOW_RTF * self.real_time_factor:
            self._slow_s, self._slow_sum = 0.0, 0.0
            return
        self._slow_s += wall
        self._slow_sum += rtf * wall
        if self._slow_s >= SLOW_FOR_S:
            self._warned_slow = True
            self.get_logger().warning(
                f"real-time factor {self._slow_sum / self._slow_s:.2f} for {self._slow_s:.0f} s (target "
                f"{self.real_time_factor:g}): this machine does not keep up with {1.0 / self.period:.0f} "
                f"passes/s publishing {1.0 / self.pub_period:.0f} Hz. To reach real time: a lower "
                f"publish_rate (e.g. -p publish_rate:=250.0), fewer use_sim_time readers or a lower clock_rate, "
                f"fewer other processes on the cores (doc/sim.md, 'Real time'). "
                + ("With clock:=sim everything stays consistent, only slower." if self.clock_mode == "sim" else
                   "With clock:=wall the stamps jump at each slip: clock:=sim slows the loop down instead."))

