"""ledyn_live: the live loop in one command — the simulated arm, the inverse-dynamics node and the
reference, wired as doc/sim.md shows.

    ledyn_live [--model puma560] [--payload KG [--payload-com X,Y,Z]] [--speed-scale 2.0] [--duration S]
               [--sim-payload KG [--sim-payload-com X,Y,Z] [--sim-payload-at T_PICK[,T_DROP]]]
               [--estimate-payload] [--publish-rate HZ]
               [--rerun spawn|connect[:url]|save:FILE] [--record] [--bag-dir bags] [--out DIR]
               [--excitation FILE] [--truth-model MODEL] [--command-terms TERM...] [--one-process]

Starts, through the package's supervisor (``supervisor``), the three processes of :func:`plan`:
``sim_arm`` (MuJoCo) applying ``/inverse_dynamics/effort_command``, ``inverse_dynamics`` with
``state_source=reference`` (the feed-forward is computed from the desired q, q̇, q̈ — never from
the arm's own differenced acceleration, which a PD loop cannot hold) and ``trajectory_publisher``.
It prints what runs (each process's command line and pid, its log), publishes ``--payload`` on
``payload`` (transient local: what the node is told), has the sim carry ``--sim-payload`` (its own
parameters; by default the same as ``--payload``), optionally at the sim times of
``--sim-payload-at`` (a pick-up, and a put-down). With ``--estimate-payload`` a fourth process,
``payload_estimator``, estimates what the arm carries from joint_states and is the only node
``inverse_dynamics`` takes a payload from (``payload_publishers``); nothing else publishes on
``payload`` then (``--payload`` is refused). It prints a status line every few
seconds from ``/diagnostics`` and ``/sim_arm/tracking_error``, and stops everything cleanly on
Ctrl-C, SIGTERM or after ``--duration``. Exit 0 when every process ran to the end and stopped
cleanly; otherwise 1, naming the process that did not (and its log's tail); 2 for bad arguments.

``--one-process``: the same nodes in this one process, on one executor (``one_process``).

``launch/live.launch.py`` starts the same three from the same :func:`plan`, for a full ROS 2
install with ``ros2 launch``.
"""
from __future__ import annotations

import argparse
import math
import re
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from ..bags.topics import FRICTION, PARTS
from .supervisor import Supervisor, command, interrupt_on_signals, interrupts_deferred, parsed_args

NODE = "inverse_dynamics"
SIM = "sim_arm"
ESTIMATOR = "payload_estimator"
STATUS_PERIOD_S = 2.0
SLOW_RTF = 0.95              # the sim's real-time factor below this for SLOW_LINES status lines in a row
SLOW_LINES = 3               # (after the first one with a figure): one warning, what to change
START_TIMEOUT_S = 60.0
PLOTS_STATUS_PERIOD_S = 0.25  # the statuses' period with the payload plots (their points)
COMMAND_TERMS = PARTS + (FRICTION,)     # the node's command_terms choices
RERUN = re.compile(r"^(spawn|connect(:.+)?|save:.+)$")


@dataclass
class Process:
    """One executable of the loop: what ``ros2 run``, ``ros2 launch`` and ledyn_live all start."""
    executable: str
    parameters: dict = field(default_factory=dict)
    remappings: list = field(default_factory=list)      # [(from, to)]

    def ros_args(self, ns: str = "") -> list[str]:
        args = ["--ros-args"] + (["-r", f"__ns:={ns}"] if ns else [])
        for k, v in self.parameters.items():
            args += ["-p", f"{k}:={_param_text(v)}"]
        for a, b in self.remappings:
            args += ["-r", f"{a}:={b}"]
        return args

    def command_line(self) -> str:
        """As a user types it (console script on PATH)."""
        return " ".join([self.executable, *self.ros_args()])


def _param_text(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, (list, tuple)):          # a ROS array, one word on a command line
        return "[" + ",".join(_param_text(x) for x in v) + "]"
    return str(v)


def plan(model="puma560", speed_scale=2.0, record=False, bag_dir="bags", rerun="", ns="",
         state_source="reference", command_terms=None, publish_rate=None, sim_payload=None,
         sim_payload_at=(), estimate_payload=False, excitation="", truth_model="",
         status_period=None) -> list[Process]:
    """The three processes of the live loop, wired right (values may be launch substitutions);
    four with ``estimate_payload`` (``payload_estimator``, on the same model and clock, the one
    publisher the node takes ``payload`` from).

    The sim is the clock (``clock:=sim``, published on ``/clock``; the others ``use_sim_time``): a
    busy machine slows the whole loop down instead of making the sim skip time under the others.
    ``ns``: a namespace for all three (start them with ``ros_args(ns)``); ``state_source`` and
    ``command_terms``: other wirings, for measuring them. ``publish_rate``: the sim's joint_states
    rate, Hz (None: its default, 1 kHz); above 1 kHz its physics step shrinks to one publish period.
    ``sim_payload``: (kg, (x, y, z)) the sim carries (its parameters; the COM in the last link's
    frame), from the start or at the sim times ``sim_payload_at`` ((T_PICK,) or (T_PICK, T_DROP)).
    ``excitation``: an excitation trajectory file the reference follows instead of the sinusoids
    (trajectory_publisher's ``excitation_file``). ``truth_model``: the description the sim simulates
    (its inertials and ``<dynamics>`` friction), when it is not the node's ``model``. ``status_period``:
    the /diagnostics period of the sim, the node and the estimator, s (None: their defaults, 1 s)."""
    clock = [("/clock", f"{ns}/clock")] if ns else []
    node_params = {"model": model, "state_source": state_source, "use_sim_time": True}
    if command_terms is not None:
        node_params["command_terms"] = "[" + ", ".join(command_terms) + "]"
    if record:
        node_params.update(record=True, bag_dir=bag_dir)
    if rerun:
        node_params["rerun"] = rerun
    if estimate_payload:
        node_params["payload_publishers"] = [ESTIMATOR]
    sim_params = {"model": truth_model or model, "clock": "sim"}
    if sim_payload is not None and sim_payload[0] > 0:
        sim_params["payload_mass"] = float(sim_payload[0])
        if any(sim_payload[1]):
            sim_params["payload_com"] = [float(c) for c in sim_payload[1]]
        if sim_payload_at:
            sim_params["payload_at"] = [float(t) for t in sim_payload_at]
    if publish_rate is not None:
        sim_params["publish_rate"] = float(publish_rate)
        if publish_rate > 1000.0:
            sim_params["timestep"] = 1.0 / float(publish_rate)
    traj_params = {"model": model, "speed_scale": speed_scale, "use_sim_time": True}
    if excitation:
        traj_params["excitation_file"] = excitation
    if status_period is not None:
        sim_params["status_period"] = node_params["diagnostics_period"] = float(status_period)
    procs = [
        Process("sim_arm", sim_params, [("effort_command", f"{ns}/{NODE}/effort_command")]),
        Process(NODE, node_params, clock),
        Process("trajectory_publisher", traj_params, clock),
    ]
    if estimate_payload:
        est_params = {"model": model, "use_sim_time": True}
        if status_period is not None:
            est_params["diagnostics_period"] = float(status_period)
        procs.append(Process(ESTIMATOR, est_params, clock))
    return procs


# ----------------------------------------------------------------------------------- the monitor
class Monitor:
    """ledyn_live's own rclpy node: publishes the payload and reads the node's and the sim's
    diagnostics for the status lines — the sim's tracking error too, which its diagnostics carry
    (RMS and max of q_ref − q over the states of each period): taking ``~/tracking_error`` itself at
    the publish rate cost this process a third of a core (issue 27). ``err_sq``, ``err_n`` and
    ``err_max`` sum those periods up (reset them to start a new sum). ``plots``: a
    ``viz.payload_plots.PayloadPlots`` each status goes to as well (``--estimate-payload --rerun``)."""
    plots = None

    taken = 0                                # /diagnostics messages taken (the one process's catch-up counts them)

    def __init__(self, robot, payload_kg: float = 0.0, payload_com=(0.0, 0.0, 0.0), ns: str = "",
                 own_executor: bool = True):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import InertiaStamped
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.signals import SignalHandlerOptions

        from ..ros import qos
        from ..ros.conversions import payload_msg

        self.rclpy = rclpy
        self.owns_context = not rclpy.ok()
        if self.owns_context:
            rclpy.init(signal_handler_options=SignalHandlerOptions.NO)   # ours: Ctrl-C stops the children
        self.node = rclpy.create_node("ledyn_live")
        self.names = {"node": f"{ns}/{NODE}", "sim": f"{ns}/{SIM}", "estimator": f"{ns}/{ESTIMATOR}"}
        self.executor = None                 # own_executor False: spun by the one of ledyn_live --one-process
        if own_executor:
            self.executor = SingleThreadedExecutor()
            self.executor.add_node(self.node)
        self.diag: dict[str, dict] = {}
        self.err_sq, self.err_n, self.err_max = 0.0, 0, 0.0
        self._seen, self._slow, self._warned = 0, [], False        # slow_warning's
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, qos.DIAGNOSTICS)
        self.pub_payload = None
        if payload_kg > 0:
            self.pub_payload = self.node.create_publisher(InertiaStamped, f"{ns}/payload", qos.PAYLOAD)
            # transient local: late subscribers get it too
            self.pub_payload.publish(payload_msg(payload_kg, payload_com, frame_id=robot.links[-1].name))

    def _on_diag(self, msg):
        self.taken += 1
        for st in msg.status:
            for who, name in self.names.items():
                if st.name.startswith(f"{name}:"):
                    values = self.diag[who] = {kv.key: kv.value for kv in st.values}
                    if who == "sim":
                        self._on_error(values)
                    if self.plots is not None:
                        self.plots.take(who, msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, values)

    def _on_error(self, values: dict):
        """One period of the sim's tracking error (its diagnostics) into the sums."""
        try:
            n = int(values.get("tracking_error_samples", "0"))
            rms = float(values["tracking_error_rms_rad"]) if n else 0.0
            peak = float(values.get("tracking_error_max_rad", "0"))
        except (KeyError, ValueError):
            return                           # a sim without these keys: no tracking error shown
        if n and math.isfinite(rms) and math.isfinite(peak):
            self.err_sq += rms * rms * n
            self.err_n += n
            self.err_max = max(self.err_max, peak)

    def spin(self, seconds: float):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            with interrupts_deferred():      # Ctrl-C raised inside a message's conversion is no interrupt
                self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def slow_warning(self) -> str | None:
        """Once: a warning when the sim's real-time factor stayed below SLOW_RTF for SLOW_LINES status
        lines in a row (call once per status line); None otherwise."""
        if self._warned:
            return None
        try:
            rtf = float(self.diag.get("sim", {}).get("real_time_factor", "nan"))
        except ValueError:
            return None
        if not math.isfinite(rtf):
            return None
        self._seen += 1
        if self._seen == 1 or rtf >= SLOW_RTF:      # the first figure covers the start-up
            self._slow = []
            return None
        slow = self._slow
        slow.append(rtf)
        if len(slow) < SLOW_LINES:
            return None
        self._warned = True
        return (f"ledyn_live: warning: the simulated arm runs at {min(slow):.2f}-{max(slow):.2f} of real time "
                f"(the last {SLOW_LINES * STATUS_PERIOD_S:g} s; everything stays in step on its clock, only "
                "slower): this machine does not keep up. To reach real time: --publish-rate 250 (the sim's "
                "joint_states; the feed-forward comes from the reference either way), fewer other programs "
                "on the cores; doc/sim.md, 'Real time', says what the loop costs.")

    def status_line(self, elapsed: float) -> str:
        sim, node = self.diag.get("sim", {}), self.diag.get("node", {})
        rms = math.sqrt(self.err_sq / self.err_n) if self.err_n else math.nan
        self.err_sq, self.err_n, max_err, self.err_max = 0.0, 0, self.err_max, 0.0
        return (f"ledyn_live: {elapsed:5.1f} s | sim {sim.get('publish_rate_achieved_hz', '?')} Hz, "
                f"real-time factor {sim.get('real_time_factor', '?')}, divergences {sim.get('divergences', '?')}"
                f", slips {sim.get('slips', '?')}, sim time {sim.get('sim_time_s', '?')} s in "
                f"{sim.get('wall_time_s', '?')} s"
                f" | node computed {node.get('computed_total', '?')} of "
                f"{node.get('received.' + node.get('state_source', 'reference'), '?')} "
                f"{node.get('state_source', 'reference')}, rejected {node.get('rejected_total', '?')} | tracking error RMS {rms:.2e}, "
                f"max {max_err:.2e} rad" + self._payload_text())

    def _payload_text(self) -> str:
        """What the sim carries, what the node carries (and from whom), the estimator's state: once
        a payload is in play."""
        sim, node, est = (self.diag.get(k, {}) for k in ("sim", "node", "estimator"))
        carried = sim.get("payload_kg", "0.0") not in ("0.0", "0")
        told = node.get("payload_mass_kg", "0.0") not in ("0.0", "0", "")
        if not (carried or told or est):
            return ""
        text = (f" | payload: sim {sim.get('payload_kg', '?')} kg, node {node.get('payload_mass_kg', '?')} kg"
                f" from {node.get('payload_from', '?')}")
        if est:
            text += (f", estimator {est.get('state', '?')} {_short(est.get('estimate_mass_kg'))} ± "
                     f"{_short(est.get('sigma_mass_kg'))} kg, com {est.get('estimate_com_m', '?')} m")
        return text

    def close(self):
        self.node.destroy_node()
        if self.owns_context:
            self.rclpy.try_shutdown()


def print_status(monitor: Monitor, elapsed: float) -> None:
    """A status line (stdout) and, once, the slow warning (stderr)."""
    print(monitor.status_line(elapsed), flush=True)
    warning = monitor.slow_warning()
    if warning:
        print(warning, file=sys.stderr, flush=True)


def _short(text) -> str:
    try:
        return f"{float(text):.4g}"
    except (TypeError, ValueError):
        return "?"


# ----------------------------------------------------------------------------------- the command
def _floats3(text: str):
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if len(v) != 3 or not all(math.isfinite(x) for x in v):
        raise argparse.ArgumentTypeError(f"expected x,y,z in metres, got {text!r}")
    return v


def _nonneg(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (math.isfinite(v) and v >= 0):
        raise argparse.ArgumentTypeError(f"expected a number >= 0, got {text!r}")
    return v


def _positive(text: str) -> float:
    v = _nonneg(text)
    if not 0 < v <= 100000:
        raise argparse.ArgumentTypeError(f"expected a rate in Hz > 0 and <= 100000, got {text!r}")
    return v


def _times(text: str) -> tuple:
    try:
        v = tuple(float(x) for x in text.split(","))
    except ValueError:
        v = ()
    if not (1 <= len(v) <= 2 and all(math.isfinite(x) and x >= 0 for x in v) and list(v) == sorted(v)):
        raise argparse.ArgumentTypeError(f"expected T_PICK or T_PICK,T_DROP in s of sim time (>= 0, in "
                                         f"order), got {text!r}")
    return v


def _rerun(text: str) -> str:
    if text and not RERUN.match(text):
        raise argparse.ArgumentTypeError(f"expected spawn, connect, connect:<url> or save:<file.rrd>, got {text!r}")
    return text


def parse_args(argv):
    p = argparse.ArgumentParser(prog="ledyn_live", description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default="puma560", help="arm model: a name from config/ or a YAML/URDF path")
    p.add_argument("--payload", type=_nonneg, default=0.0, help="payload mass at the hand, kg (default 0)")
    p.add_argument("--payload-com", type=_floats3, default=(0.0, 0.0, 0.0),
                   help="the payload's centre of mass in the last link's frame, m (default 0,0,0)")
    p.add_argument("--sim-payload", type=_nonneg, default=None, metavar="KG",
                   help="the payload the sim carries, kg, whatever the node is told (default: --payload)")
    p.add_argument("--sim-payload-com", type=_floats3, default=None, metavar="X,Y,Z",
                   help="its centre of mass in the last link's frame, m (default: --payload-com)")
    p.add_argument("--sim-payload-at", type=_times, default=(), metavar="T_PICK[,T_DROP]",
                   help="the sim picks the payload up at sim time T_PICK s (and puts it down at T_DROP); "
                        "default: carried from the start")
    p.add_argument("--estimate-payload", action="store_true",
                   help="start payload_estimator too: the node takes its payload from it alone")
    p.add_argument("--speed-scale", type=_nonneg, default=2.0, help="the reference's speed scale (default 2)")
    p.add_argument("--truth-model", default="", metavar="MODEL", help="the sim simulates this description "
                   "(the arm's truth: other inertials, <dynamics> friction) instead of --model; same joints")
    p.add_argument("--excitation", default="", metavar="FILE", help="follow this excitation trajectory "
                   "(python -m ledyn_ros.identify.excitation --out FILE) instead of the sinusoids")
    p.add_argument("--command-terms", nargs="+", default=None, metavar="TERM", choices=COMMAND_TERMS,
                   help="the parts the node sums into its effort_command (its command_terms): inertial, "
                        "coriolis, gravity, friction (default: the node's, all three parts from the reference)")
    p.add_argument("--duration", type=_nonneg, default=0.0, help="stop after this many seconds (0: at Ctrl-C)")
    p.add_argument("--publish-rate", type=_positive, default=None, metavar="HZ",
                   help="the sim's joint_states rate (default 1000; above it the physics step is 1/HZ)")
    p.add_argument("--rerun", type=_rerun, default="", help="the node's live plots: spawn, connect[:url], save:FILE")
    p.add_argument("--record", action="store_true", help="the node records an MCAP bag in --bag-dir")
    p.add_argument("--bag-dir", default="bags", help="folder of the node's bag (default bags)")
    p.add_argument("--out", default=None, help="folder of the processes' logs (default out/live_<time>)")
    p.add_argument("--one-process", action="store_true",
                   help="the sim, the node and the reference in this one process, on one executor (the same "
                        "topics, parameters and QoS; the nodes log to this console)")
    args = p.parse_args(argv)
    if args.one_process:
        from .one_process import refusal
        why = refusal(args)
        if why:
            p.error(why)
    if args.estimate_payload and args.payload > 0:
        p.error("--payload: nothing but the estimator may publish the node's payload with --estimate-payload "
                "(the sim's is --sim-payload)")
    mass = args.payload if args.sim_payload is None else args.sim_payload
    if args.sim_payload_at and not mass > 0:
        p.error("--sim-payload-at: needs a payload for the sim (--sim-payload KG)")
    if args.command_terms is not None and len(set(args.command_terms)) != len(args.command_terms):
        p.error(f"--command-terms: a term is named twice in {args.command_terms}")
    if args.sim_payload is None and args.sim_payload_com is not None:
        p.error("--sim-payload-com: needs --sim-payload KG")
    com = args.payload_com if args.sim_payload_com is None else args.sim_payload_com
    args.sim_load = (mass, com)
    return args


def plots_wanted(args) -> bool:
    return bool(args.rerun and args.estimate_payload)


def open_plots(rerun_target: str):
    """The payload plots for ``--estimate-payload --rerun`` (doc/payload.md); None, said, when they
    cannot be made (the node's own plots and the loop go on)."""
    from ..dynamics import LedynError
    try:
        from ..viz.payload_plots import PayloadPlots, plots_target
        plots = PayloadPlots(plots_target(rerun_target))
    except (ImportError, LedynError) as e:
        print(f"ledyn_live: no payload plots: {e}", file=sys.stderr, flush=True)
        return None
    print(f"ledyn_live: payload plots (estimate, sim, node, tracking error) to {plots.where}", flush=True)
    return plots


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parsed_args(parse_args, argv)
    if isinstance(args, int):
        return args
    from ..dynamics import LedynError, load_model
    try:
        robot = load_model(args.model)
    except (LedynError, OSError) as e:
        print(f"ledyn_live: --model: {e}", file=sys.stderr)
        return 2
    if args.truth_model:                    # refused here, before anything starts
        try:
            truth = load_model(args.truth_model)
        except (LedynError, OSError) as e:
            print(f"ledyn_live: --truth-model: {e}", file=sys.stderr)
            return 2
        if list(truth.joint_names) != list(robot.joint_names):
            print(f"ledyn_live: --truth-model: joints {list(truth.joint_names)} are not --model's "
                  f"{list(robot.joint_names)}", file=sys.stderr)
            return 2
    if args.excitation:
        from ..sim.trajectory import ExcitationError, ExcitationTrajectory
        try:
            ExcitationTrajectory.from_file(robot, args.excitation)
        except ExcitationError as e:
            print(f"ledyn_live: --excitation: {e}", file=sys.stderr)
            return 2
    procs = plan(args.model, args.speed_scale, args.record, args.bag_dir, args.rerun,
                 publish_rate=args.publish_rate, sim_payload=args.sim_load, sim_payload_at=args.sim_payload_at,
                 estimate_payload=args.estimate_payload, excitation=args.excitation,
                 truth_model=args.truth_model, command_terms=args.command_terms,
                 status_period=PLOTS_STATUS_PERIOD_S if plots_wanted(args) else None)
    if args.one_process:
        from .one_process import run
        return run(procs, robot, args)
    stamp = datetime.now(timezone.utc).strftime("%Y%m%d_%H%M%S")
    out = Path(args.out) if args.out else Path("out") / f"live_{stamp}"
    plots = open_plots(args.rerun) if plots_wanted(args) else None
    interrupt_on_signals()
    children = Supervisor(out)
    monitor = None
    started = []
    failed = None
    try:
        for p in procs:
            child = children.start(p.executable, command(p.executable, *p.ros_args()))
            started.append(child)
            print(f"ledyn_live: started {p.executable} (pid {child.pid}): {p.command_line()}", flush=True)
        print(f"ledyn_live: logs in {out}/; " + (f"stopping after {args.duration:g} s" if args.duration
                                                   else "Ctrl-C stops everything"), flush=True)
        monitor = Monitor(robot, args.payload, args.payload_com)
        monitor.plots = plots
        t0 = time.monotonic()
        next_status = t0 + STATUS_PERIOD_S
        while not args.duration or time.monotonic() - t0 < args.duration:
            monitor.spin(0.1)
            gone = [c for c in started if not c.alive()]
            if gone:
                failed = gone[0]
                print(f"ledyn_live: {failed.name} exited ({failed.proc.returncode}) while running; log "
                      f"{failed.log_path}:\n{failed.tail()}", file=sys.stderr, flush=True)
                break
            if time.monotonic() >= next_status:
                print_status(monitor, time.monotonic() - t0)
                next_status += STATUS_PERIOD_S
    except KeyboardInterrupt:
        print("\nledyn_live: interrupted; stopping ...", file=sys.stderr, flush=True)
    finally:
        interrupt_on_signals(ignore=True)       # a second Ctrl-C must not cut the cleanup short
        if monitor is not None:
            try:
                monitor.close()
            except Exception:  # noqa: BLE001 - the children are stopped whatever happens here
                pass
        codes = children.close()
        if plots is not None:
            plots.close()
            if plots.error:
                print(f"ledyn_live: payload plots: {plots.error}", file=sys.stderr, flush=True)
    if failed is not None:
        return 1
    bad = [(name, rc) for name, rc in codes.items() if rc != 0]
    for name, rc in bad:
        child = next(c for c in started if c.name == name)
        print(f"ledyn_live: {name} did not stop cleanly (exit {rc}); log {child.log_path}:\n{child.tail()}",
              file=sys.stderr)
    if not bad:
        print(f"ledyn_live: {', '.join(codes)} stopped cleanly", flush=True)
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
