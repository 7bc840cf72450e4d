"""The closed-loop experiment: the sim arm on a fast trajectory with the node's feed-forward, with
and without the Coriolis/centripetal part, at several speeds and payloads.

    closed_loop --out bags/closed_loop [--quick]

Two pairs run at once, each a MuJoCo arm (``sim_arm``) and its own ``inverse_dynamics`` node
(``state_source=reference``: exact feed-forward from the desired state): one node with
``command_terms=[inertial, coriolis, gravity]``, one with ``[inertial, gravity]`` (the report's f1).
Both pairs get the same reference trajectory and payload. The sims run on their own clock
(``clock:=sim``) and the experiment answers each state a sim publishes with the reference one
publish period ahead, stamped in that sim's time, so a busy machine slows a sim down but never
puts it out of step with its reference. For each payload and speed scale the reference is a
per-joint sinusoid (``ledyn_ros.sim.trajectory``) that fades in from home, runs, and fades out;
the tracking error q_ref − q each arm publishes (``~/tracking_error``) is collected between fade-in
and fade-out, and ``ledyn_ros.analysis.tracking`` reduces it to RMS and max per joint, tables
(text, Markdown, CSV) and a figure (PNG). An operating point where a sim's states had gaps or its
feed-forward timed out is run again (up to twice) and flagged if it stays disturbed.

Every process runs in one namespace of its own (``/closed_loop_<pid>``), so the experiment can run
next to anything else on the same ROS domain; all of them are stopped on exit (also on error and
Ctrl-C). With ``feedforward="core"`` the experiment computes the feed-forward itself with
``split_torques`` instead of running the nodes (a check of the sim and the pipeline without them).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..analysis.tracking import TrackingRun, table_text, write_outputs
from ..bags.stamps import stamp_ns
from ..dynamics import load_model, split_torques
from ..dynamics.report_points import LOADS
from ..sim.trajectory import SinusoidTrajectory
from .supervisor import Supervisor, command, interrupt_on_signals, interrupts_deferred

RUNS = {"all": ["inertial", "coriolis", "gravity"], "no_coriolis": ["inertial", "gravity"]}
GAP_S = 0.03                        # a gap in a sim's stamps longer than this is a disturbance
RETRIES = 2                         # a disturbed operating point is run again up to this often
STALE_S = 0.025                     # feed-forward older than this (sim time) is stale ...
STALE_FRACTION = 0.02               # ... and more than this share of stale states is a disturbance


class ExperimentError(RuntimeError):
    pass


@dataclass
class Config:
    model: str = "puma560"
    speeds: tuple = (0.5, 1.0, 2.0, 3.0)
    payloads: tuple = LOADS              # the report's loads (Tables 2-4)
    seconds: float = 6.0                 # per operating point, fades included
    ramp: float = 1.0                    # fade-in / fade-out, s
    settle: float = 0.5                  # rest at home between operating points, s
    payload_settle: float = 1.5          # rest at home after a payload change, s (sim time)
    sim_publish_rate: float = 250.0      # Hz: also the reference rate (physics stays at the 1 ms step)
    real_time_factor: float = 0.5        # what the sims aim at (a busy machine slows them further);
                                         # below 1 the pipeline's wall-clock latency costs less sim time
    sim_timestep: float = 1e-3
    pd_bandwidth: float = 4.0            # Hz, the sims' derived PD gains
    payload_com: tuple = (0.0, 0.0, 0.05)        # m, last link frame
    payload_gyration: float = 0.03               # m: inertia m·k² about each axis of the payload's COM
    feedforward: str = "node"            # "node" (inverse_dynamics processes) | "core" (in-process)
    startup_timeout: float = 40.0
    segment_timeout: float = 120.0       # wall time for one operating point
    retries: int = RETRIES               # a disturbed operating point is run again up to this often

    @classmethod
    def quick(cls, **kw):
        base = dict(speeds=(1.0, 3.0), payloads=(0.0, 2.0), seconds=3.0, ramp=0.6, payload_settle=1.0,
                    retries=1)
        base.update(kw)
        return cls(**base)


# ----------------------------------------------------------------------------------- the driver
class _Driver:
    """The experiment's own rclpy node: for each pair (sim + node), publishes the reference in step
    with that sim's clock, and the payload; collects the sim's tracking errors.

    Each state a sim publishes (its ``~/tracking_error``, stamped with sim time) is answered with the
    reference for one publish period later, so the references follow the sim's own clock: a sim that
    a busy machine slows down gets its references (and, through its node, its feed-forward) as slowly.
    """

    def __init__(self, ns: str, robot, feedforward: str, lead_ns: int):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import InertiaStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64MultiArray
        from trajectory_msgs.msg import JointTrajectory

        from ..ros import qos
        from ..ros.conversions import command_msg, payload_msg, reference_msg

        self.rclpy = rclpy
        self.owns_context = not rclpy.ok()
        if self.owns_context:
            # our own handlers (main): Ctrl-C / SIGTERM raise, so the children are always stopped
            from rclpy.signals import SignalHandlerOptions
            rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
        self.ns = ns
        self.robot = robot
        self.robot_loaded = robot
        self.lead_ns = int(lead_ns)
        self.reference_msg, self.command_msg, self.payload_msg = reference_msg, command_msg, payload_msg
        self.node = Node("closed_loop_driver", namespace=ns)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self.home = SinusoidTrajectory(robot).home
        self.pub_ref, self.pub_payload, self.pub_ff = {}, {}, {}
        self.samples = {run: [] for run in RUNS}          # (stamp_ns, error (n,), ff (n,))
        self.refs = {run: [] for run in RUNS}             # (stamp_ns, q, qd, qdd) sent
        self.sim_now = {run: None for run in RUNS}        # the last stamp heard from each sim
        self.active = {run: None for run in RUNS}         # (trajectory, t0_ns) or None: hold home
        for run in RUNS:
            pns = self.pair_ns(run)
            self.pub_ref[run] = self.node.create_publisher(JointTrajectory, f"{pns}/reference", qos.REFERENCE)
            # the node's payload and the sim's own (sim_arm never takes the node's topic)
            self.pub_payload[run] = [self.node.create_publisher(InertiaStamped, f"{pns}/{t}", qos.PAYLOAD)
                                     for t in ("payload", "sim/payload")]
            if feedforward == "core":
                self.pub_ff[run] = self.node.create_publisher(Float64MultiArray, self.ff_topic(run), qos.OUTPUT)
            self.node.create_subscription(JointState, f"{pns}/sim/tracking_error",
                                          lambda m, run=run: self._on_error(run, m), qos.OUTPUT)
        self.diag = {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, qos.DIAGNOSTICS)

    def pair_ns(self, run: str) -> str:
        return f"{self.ns}/{run}"

    def ff_topic(self, run: str) -> str:
        return f"{self.pair_ns(run)}/id/effort_command"

    def _on_error(self, run, msg):
        st = msg.header.stamp
        ns = stamp_ns(st)
        self.samples[run].append((ns, np.array(msg.position), np.array(msg.effort)))
        self.sim_now[run] = ns
        t_ns = ns + self.lead_ns
        seg = self.active[run]
        if seg is None:
            q, qd, qdd = self.home, np.zeros(self.robot.n), np.zeros(self.robot.n)
        else:
            traj, t0 = seg
            q, qd, qdd = traj.sample((t_ns - t0) * 1e-9)
        self.pub_ref[run].publish(self.reference_msg(self.robot.joint_names, q, qd, qdd, t_ns))
        self.refs[run].append((t_ns, q, qd, qdd))
        if run in self.pub_ff:
            parts = split_torques(self.robot_loaded, q, qd, qdd)
            self.pub_ff[run].publish(self.command_msg(parts.total if run == "all" else parts.without_coriolis()))

    def _on_diag(self, msg):
        for st in msg.status:
            for run in RUNS:
                if st.name.startswith(f"{self.pair_ns(run)}/sim:"):
                    self.diag[run] = {kv.key: kv.value for kv in st.values}

    def spin(self, seconds: float, until=None):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            with interrupts_deferred():      # see supervisor.interrupts_deferred
                self.executor.spin_once(timeout_sec=max(0.0, min(0.01, end - time.monotonic())))
            if until is not None and until():
                return True
        return False

    def publish_payload(self, mass, com, inertia, frame: str):
        msg = self.payload_msg(mass, com, inertia, frame_id=frame)
        for pubs in self.pub_payload.values():
            for pub in pubs:
                pub.publish(msg)
        self.robot_loaded = self.robot.with_payload(mass, com=com, inertia=inertia) if mass > 0 else self.robot

    def connected(self, expect_nodes: bool) -> bool:
        n = self.node
        for run in RUNS:
            pns = self.pair_ns(run)
            if n.count_publishers(f"{pns}/sim/tracking_error") < 1:
                return False
            if n.count_subscribers(f"{pns}/reference") < (2 if expect_nodes else 1):
                return False
            if expect_nodes and n.count_publishers(self.ff_topic(run)) < 1:
                return False
        return True

    def sim_time_passed(self, since: dict, seconds: float) -> bool:
        return all(self.sim_now[r] is not None and self.sim_now[r] - since[r] >= seconds * 1e9 for r in RUNS)

    def close(self):
        self.node.destroy_node()
        if self.owns_context:
            self.rclpy.try_shutdown()


def _check_alive(children):
    for c in children.children:
        if not c.alive():
            raise ExperimentError(f"{c.name} exited ({c.proc.returncode}):\n{c.tail()}")


def feedforward_age(refs, samples, model, run: str) -> np.ndarray:
    """For each tracking sample (stamp, error, ff in use): how old (sim time, s) the reference is
    whose feed-forward the arm was applying — found by matching the applied values against the
    feed-forward of every reference sent (same parts as the node computes). NaN where none matches."""
    if not refs or not samples:
        return np.full(len(samples), np.nan)
    st = np.array([r[0] for r in refs], dtype=np.int64)
    parts = split_torques(model, np.array([r[1] for r in refs]), np.array([r[2] for r in refs]),
                          np.array([r[3] for r in refs]))
    F = parts.total if run == "all" else parts.without_coriolis()
    scale = max(float(np.abs(F).max()), 1e-9)
    ages = np.full(len(samples), np.nan)
    for k, (t, _, f) in enumerate(samples):
        hi = int(np.searchsorted(st, t, side="right"))
        lo = max(0, hi - 200)
        if hi == lo or f.shape != F.shape[1:]:
            continue
        d = np.abs(F[lo:hi] - f).max(axis=1)
        j = int(np.argmin(d))
        if d[j] <= 1e-6 * scale:
            ages[k] = (t - st[lo + j]) * 1e-9
    return ages


def _segment(driver, robot, traj, t0, cfg, payload, speed):
    """The two TrackingRuns of one operating point, and per sim the disturbances seen in it: stamp
    gaps > GAP_S (states lost), states where the feed-forward had timed out (none applied), and
    states whose feed-forward was older than STALE_S (a process held up by the machine's load)."""
    runs, disturbances = [], {}
    loaded = driver.robot_loaded
    for run in RUNS:
        lo = t0[run] + int(cfg.ramp * 1e9)
        hi = t0[run] + int((cfg.seconds - cfg.ramp) * 1e9)
        win = [(st, e, f) for (st, e, f) in driver.samples[run] if lo <= st <= hi and e.size == robot.n]
        if len(win) < 5:
            raise ExperimentError(f"only {len(win)} tracking samples from {run} at payload {payload} kg, "
                                  f"speed {speed}")
        st = np.array([w[0] for w in win], dtype=np.int64)
        gaps = int(np.sum(np.diff(st) > GAP_S * 1e9))
        no_ff = int(sum(not np.any(f != 0) for (_, _, f) in win))
        ages = feedforward_age(driver.refs[run], win, loaded, run)
        known = ages[np.isfinite(ages)]
        stale = int(np.sum(known > STALE_S)) + int(np.sum(~np.isfinite(ages)))
        disturbances[run] = gaps + no_ff + (stale if stale > STALE_FRACTION * len(win) else 0)
        runs.append(TrackingRun(robot.name, payload, speed, run, list(robot.joint_names),
                                np.array([w[1] for w in win]), float(traj.peak_velocity().max()),
                                extra=dict(gaps=gaps, no_feedforward=no_ff, stale=stale,
                                           ff_age_median_ms=float(np.median(known) * 1e3) if known.size else np.nan,
                                           ff_age_p95_ms=float(np.percentile(known, 95) * 1e3) if known.size else np.nan)))
    return runs, disturbances


def run_experiment(cfg: Config, out_dir, log=print) -> tuple[list, dict]:
    """Run every operating point; returns (TrackingRuns, output paths). Raises ExperimentError."""
    if cfg.feedforward not in ("node", "core"):
        raise ExperimentError(f"feedforward must be 'node' or 'core', got {cfg.feedforward!r}")
    robot = load_model(cfg.model)
    out_dir = Path(out_dir)
    ns = f"/closed_loop_{os.getpid()}"
    children = Supervisor(out_dir / "logs")
    expect_nodes = cfg.feedforward == "node"
    driver = None
    runs, status = [], {}
    try:
        for run, terms in RUNS.items():
            pns = f"{ns}/{run}"
            children.start(f"sim_{run}", command(
                "sim_arm", "--ros-args", "-r", f"__ns:={pns}", "-r", "__node:=sim",
                "-r", f"effort_command:={pns}/id/effort_command",
                "-p", f"model:={cfg.model}", "-p", f"publish_rate:={cfg.sim_publish_rate}",
                "-p", f"timestep:={cfg.sim_timestep}", "-p", f"pd_bandwidth:={cfg.pd_bandwidth}",
                "-p", "clock:=sim", "-p", f"real_time_factor:={cfg.real_time_factor}",
                "-p", "feedforward_timeout:=0.1", "-p", "status_period:=1.0"))
            if expect_nodes:
                children.start(f"id_{run}", command(
                    "inverse_dynamics", "--ros-args", "-r", f"__ns:={pns}", "-r", "__node:=id",
                    "-p", f"model:={cfg.model}", "-p", "state_source:=reference",
                    "-p", "payload_model:=rigid_body", "-p", f"command_terms:=[{', '.join(terms)}]",
                    "-p", "diagnostics_period:=1.0"))
        driver = _Driver(ns, robot, cfg.feedforward, lead_ns=int(1e9 / cfg.sim_publish_rate))
        zeros3 = np.zeros((3, 3))
        frame = robot.links[-1].name

        deadline = time.monotonic() + cfg.startup_timeout
        while not driver.connected(expect_nodes):
            _check_alive(children)
            if time.monotonic() > deadline:
                raise ExperimentError(f"the sims/nodes did not come up within {cfg.startup_timeout} s; "
                                      f"logs in {children.log_dir}")
            driver.spin(0.1)
        driver.publish_payload(0.0, (0, 0, 0), zeros3, frame)

        def ff_flows():
            return all(any(np.any(f != 0) for (_, _, f) in driver.samples[r][-20:]) for r in RUNS)
        if not driver.spin(max(1.0, deadline - time.monotonic()), until=ff_flows):
            _check_alive(children)
            raise ExperimentError(f"no feed-forward reached the sim arms; logs in {children.log_dir}")
        log(f"closed loop: {robot.name}, 2 sims (sim clock) and "
            f"{'2 inverse_dynamics nodes' if expect_nodes else 'in-process feed-forward'} up; "
            f"{len(cfg.payloads)} payload(s) x {len(cfg.speeds)} speed(s), {cfg.seconds} s of sim time each")

        for payload in cfg.payloads:
            driver.publish_payload(payload, cfg.payload_com, np.eye(3) * payload * cfg.payload_gyration ** 2,
                                   frame)
            since = dict(driver.sim_now)
            driver.spin(60.0, until=lambda: driver.sim_time_passed(since, cfg.payload_settle))
            for speed in cfg.speeds:
                for attempt in range(cfg.retries + 1):
                    traj = SinusoidTrajectory(robot, speed_scale=speed, ramp_time=cfg.ramp, duration=cfg.seconds)
                    for r in RUNS:
                        driver.samples[r].clear()
                        driver.refs[r].clear()
                    t0 = dict(driver.sim_now)
                    for r in RUNS:
                        driver.active[r] = (traj, t0[r])
                    done = driver.spin(cfg.segment_timeout,
                                       until=lambda: driver.sim_time_passed(t0, cfg.seconds + cfg.settle))
                    for r in RUNS:
                        driver.active[r] = None
                    _check_alive(children)
                    if not done:
                        raise ExperimentError(f"the sims did not run {cfg.seconds} s within "
                                              f"{cfg.segment_timeout} s of wall time")
                    seg, dist = _segment(driver, robot, traj, t0, cfg, payload, speed)
                    a, b = seg
                    disturbed = sum(dist.values())
                    log(f"  payload {payload:g} kg, speed {speed:g} (peak {a.peak_velocity:.2f} rad/s): RMS "
                        f"error, max over joints: {a.rms.max():.3g} with all parts, {b.rms.max():.3g} "
                        f"without Coriolis; feed-forward age median {a.extra['ff_age_median_ms']:.1f} / "
                        f"{b.extra['ff_age_median_ms']:.1f} ms"
                        + (f"  [disturbed {dist}: " + ("again]" if attempt < cfg.retries else "kept, flagged]")
                           if disturbed else ""))
                    if not disturbed or attempt == cfg.retries:
                        runs += seg
                        break
        status = {r: {k: d.get(k) for k in ("publish_rate_achieved_hz", "real_time_factor", "slips")}
                  for r, d in driver.diag.items()}
    finally:
        if driver is not None:
            driver.close()
        codes = children.close()
    paths = write_outputs(runs, out_dir)
    paths["sim_status"] = status
    paths["exit_codes"] = codes
    return runs, paths


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="closed_loop", description=__doc__.split("\n\n")[0])
    ap.add_argument("--model", default="puma560")
    ap.add_argument("--speeds", type=float, nargs="+", help="speed scales (default 0.5 1 2 3; quick: 1 3)")
    ap.add_argument("--payloads", type=float, nargs="+", help="payload masses, kg (default 0 1 2; quick: 0 2)")
    ap.add_argument("--seconds", type=float, help="per operating point, s (default 6; quick: 4)")
    ap.add_argument("--quick", action="store_true", help="fewer, shorter operating points, one retry")
    ap.add_argument("--real-time-factor", type=float, help="sim seconds per wall second the sims aim at "
                    "(default 0.5)")
    ap.add_argument("--feedforward", choices=("node", "core"), default="node",
                    help="node: inverse_dynamics processes (default); core: computed in this process")
    ap.add_argument("--out", default="bags/closed_loop", help="output folder (tables, figure, logs)")
    args = ap.parse_args(argv)

    interrupt_on_signals()
    kw = {"model": args.model, "feedforward": args.feedforward}
    if args.speeds:
        kw["speeds"] = tuple(args.speeds)
    if args.payloads:
        kw["payloads"] = tuple(args.payloads)
    if args.seconds:
        kw["seconds"] = args.seconds
    if args.real_time_factor:
        kw["real_time_factor"] = args.real_time_factor
    try:
        cfg = Config.quick(**kw) if args.quick else Config(**kw)
        if any(s < 0 for s in cfg.speeds) or any(p < 0 for p in cfg.payloads) or cfg.seconds < 2 * cfg.ramp + 0.5:
            raise ExperimentError("speeds and payloads must be >= 0 and seconds long enough for the fades")
        runs, paths = run_experiment(cfg, args.out, log=lambda s: print(s, flush=True))
    except (ExperimentError, ValueError) as exc:
        print(f"closed_loop: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("closed_loop: interrupted; every process it started has been stopped", file=sys.stderr)
        return 130
    print(table_text(runs))
    for kind in ("text", "markdown", "csv", "figure"):
        print(f"{kind}: {paths[kind]}")
    for name, st in paths["sim_status"].items():
        print(f"sim ({name}): achieved {st['publish_rate_achieved_hz']} Hz, real-time factor {st['real_time_factor']}, "
              f"slips {st['slips']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
