"""Benchmark: the inverse_dynamics node against a pass-through node (the rclpy floor), in the same run.

    scripts/netns-run .venv/bin/python benchmarks/bench_node.py [--seconds 10] [--rate 1000] [--rounds 3]
                                                                [--executors events single_threaded]
                                                                [--passthrough-raw] [--total-only]
                                                                [--rerun off save connect connect@100]

Five processes per run: a publisher of 6-joint sensor_msgs/JointState at --rate (stamp = wall time at
publish), the node (puma560) and a pass-through node (republishes every JointState it receives,
same QoS, same executor; --passthrough-raw: as bytes, without converting), both subscribed to that
one topic, this process, which receives ~/total of both and measures latency = receive time - stamp,
and a counter that subscribes to the node's five other outputs (so the node publishes all six;
--total-only leaves it out) and reads the node's diagnostics. Loss counts the published samples that
never came back, "lost in" those the node (pass-through) never received. CPU is user+system time of
each process over the measured window. Each round starts every process anew; the summary takes
medians over rounds. Prints a table and writes benchmarks/results/node.json (--no-write: not).
--rerun runs the node in several Rerun configurations in turn in each round (off, save, connect to a
real viewer process, each optionally decimated with @HZ), compares each with the node without the
sink in the same round, and writes benchmarks/results/node_rerun.json.
"""
from __future__ import annotations

import argparse
import array
import gc
import json
import math
import os
import platform
import signal
import socket
import statistics
import struct
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve()
ROOT = HERE.parents[1]
sys.path.insert(0, str(ROOT))
from ledyn_ros.bags.stamps import NS_PER_S  # noqa: E402 - after the path it comes from
sys.path.insert(0, str(HERE.parent))
import node_trace  # noqa: E402 - beside this file
RESULTS = ROOT / "benchmarks" / "results" / "node.json"
RESULTS_RERUN = ROOT / "benchmarks" / "results" / "node_rerun.json"     # runs with --rerun
RESULTS_TRACE = ROOT / "benchmarks" / "results" / "node_trace.json"     # runs with --trace and its kin
JOINTS = [f"joint_{i}" for i in range(1, 7)]
STAMP = struct.Struct("<iI")
PASSTHROUGH_INPUT = "joint_states_passthrough"     # the pass-through's own input with --input staggered


def spin_until_signal(node, executor, report) -> int:
    """Spin ``node`` until SIGINT, then print ``report()`` as JSON (the driver reads the last line)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    executor.add_node(node)
    try:
        while rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        print(json.dumps(report()), flush=True)
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


# ---- the pass-through node (role "passthrough") ----------------------------------------------
def run_passthrough(ns: str, executor_kind: str, raw: bool = False, topic: str = "joint_states") -> int:
    import rclpy
    from sensor_msgs.msg import JointState

    from ledyn_ros.ros import qos
    from ledyn_ros.ros.inverse_dynamics_node import make_executor

    rclpy.init()
    node = rclpy.create_node("passthrough", namespace=ns)
    pub = node.create_publisher(JointState, "~/total", qos.OUTPUT)
    received = [0]

    def on(msg):
        pub.publish(msg)
        received[0] += 1
    # typed: what an ordinary rclpy node does; raw: bytes in, the same bytes out (no conversion)
    node.create_subscription(JointState, topic, on, qos.JOINT_STATES, raw=raw)
    return spin_until_signal(node, make_executor(executor_kind), lambda: {"received": received[0],
                                                                           "threads_cpu_s": node_trace.thread_cpu()})


# ---- the counter (role "counter"): subscribes to the node's other outputs, so that it publishes all
def run_counter(ns: str, paths: list[str]) -> int:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.experimental import EventsExecutor
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from ledyn_ros.ros import qos

    rclpy.init()
    node = rclpy.create_node("bench_counter")
    counts = {path: {} for path in paths}
    diag = {path: {} for path in paths}

    def on_diag(msg):
        for st in msg.status:
            path = st.name.split(":")[0]
            if path in diag:
                diag[path].update({kv.key: kv.value for kv in st.values})
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, qos.DIAGNOSTICS)
    for path in paths:
        for name in ("inertial", "coriolis", "gravity", "coriolis_error", "effort_command"):
            counts[path][name] = 0

            def on(_msg, c=counts[path], k=name):
                c[k] += 1
            node.create_subscription(Float64MultiArray if name == "effort_command" else JointState,
                                     f"{path}/{name}", on, qos.OUTPUT, raw=True)

    def report():
        return {path: dict(counts[path], node_received=int(diag[path].get("received.joint_states", -1)),
                           node_computed=int(diag[path].get("computed_total", -1)),
                           node_rerun=diag[path].get("rerun")) for path in paths}
    return spin_until_signal(node, EventsExecutor(), report)


# ---- the publisher (role "pub") --------------------------------------------------------------
def run_publisher(ns: str, rate: float, seconds: float, subscribers: int, staggered: bool = False) -> int:
    import rclpy
    from sensor_msgs.msg import JointState

    from ledyn_ros.ros import qos
    from ledyn_ros.ros.conversions import float_array, time_msg

    rclpy.init()
    node = rclpy.create_node("bench_publisher", namespace=ns)
    # shared: one topic that both read; staggered: one topic each, the pass-through's half a
    # period after the node's, so that the two never wake at the same instant
    pubs = [node.create_publisher(JointState, "joint_states", qos.JOINT_STATES)]
    if staggered:
        pubs.append(node.create_publisher(JointState, PASSTHROUGH_INPUT, qos.JOINT_STATES))
    want = 1 if staggered else subscribers
    end = time.monotonic() + 60
    while any(p.get_subscription_count() < want for p in pubs) and time.monotonic() < end:
        time.sleep(0.05)
    time.sleep(2.0)                                  # let the readers match these writers fully
    n = int(rate * seconds)
    period = 1.0 / rate
    msg = JointState()
    msg.name = JOINTS
    first = last = None
    t_next = time.perf_counter()
    for i in range(n):
        x = i * period
        msg.position = float_array([math.sin(x + k) for k in range(6)])
        msg.velocity = float_array([math.cos(x + k) for k in range(6)])
        for k, pub in enumerate(pubs):
            if k:
                wait = t_next + 0.5 * period - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
            stamp = time.time_ns()
            msg.header.stamp = time_msg(stamp)
            pub.publish(msg)
            first = stamp if first is None else first
            last = stamp
        t_next += period
        wait = t_next - time.perf_counter()
        if wait > 0:
            time.sleep(wait)
    print(json.dumps({"sent": n, "first": first, "last": last}), flush=True)
    time.sleep(0.5)
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


# ---- the driver: receives both outputs and measures ------------------------------------------
def percentile(sorted_values, p):
    if not sorted_values:
        return float("nan")
    k = min(len(sorted_values) - 1, max(0, int(round(p / 100.0 * (len(sorted_values) - 1)))))
    return sorted_values[k]


def machine_noise(before: dict | None = None) -> dict:
    """CPU time stolen by the hypervisor and the share of time some task waited for a CPU (PSI),
    over the span since ``before`` (in %); without ``before``, the raw counters to pass later."""
    with open("/proc/stat") as f:
        cpu = [int(x) for x in f.readline().split()[1:]]
    try:
        with open("/proc/pressure/cpu") as f:
            some_us = int(f.readline().split("total=")[1])
    except (OSError, IndexError, ValueError):
        some_us = 0
    now = {"t": time.monotonic(), "steal": cpu[7] if len(cpu) > 7 else 0, "all": sum(cpu), "some_us": some_us}
    if before is None:
        return now
    span = max(now["t"] - before["t"], 1e-9)
    ticks = max(now["all"] - before["all"], 1)
    return {"load_avg_1min": os.getloadavg()[0], "steal_pct": 100.0 * (now["steal"] - before["steal"]) / ticks,
            "cpu_pressure_pct": 100.0 * (now["some_us"] - before["some_us"]) * 1e-6 / span}


def cpu_seconds(pid: int) -> float:
    import psutil
    t = psutil.Process(pid).cpu_times()
    return t.user + t.system


def rerun_args(config: str, workdir: Path) -> tuple[list[str], list[str] | None]:
    """The node's parameters for a --rerun configuration ("off", "save", "connect", each with an
    optional "@<max rate Hz>") and, for "connect", the command of the viewer to stream to: the
    rerun executable of rerun-sdk saving what it receives (``rerun --save``; no window needed)."""
    mode, _, max_rate = config.partition("@")
    if mode == "off" and not max_rate:
        return [], None
    args, viewer = [], None
    if mode == "save":
        args = ["-p", f"rerun:=save:{workdir / 'node.rrd'}"]
    elif mode == "connect":
        from ledyn_ros.viz.rerun_sink import viewer_executable
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            port = sock.getsockname()[1]
        viewer = [viewer_executable(), "--save", str(workdir / "viewer.rrd"), "--port", str(port)]
        args = ["-p", f"rerun:=connect:{port}"]
    else:
        raise SystemExit(f"--rerun: unknown configuration {config!r} (off, save, connect; the last two [@HZ])")
    if max_rate:
        args += ["-p", f"rerun_max_rate:={float(max_rate)}"]
    return args, viewer


def one_run(executor_kind: str, rate: float, seconds: float, all_outputs: bool,
            node_env: dict | None = None, passthrough_raw: bool = False, staggered: bool = False,
            rerun: str = "off", traced: dict | None = None) -> list[dict]:
    """One round; every process it starts goes through the package's supervisor, stopped at the end."""
    import shutil
    import tempfile

    from ledyn_ros.experiments.supervisor import Supervisor

    children = Supervisor(env=dict(os.environ, PYTHONUNBUFFERED="1"), cwd=ROOT)
    workdir = Path(tempfile.mkdtemp(prefix="bench_node_rerun_"))
    try:
        rows = _measure(children, f"/bench_{executor_kind}_{os.getpid()}", executor_kind, rate, seconds,
                        all_outputs, node_env, passthrough_raw, staggered, rerun, workdir, traced)
    finally:
        children.close()
        shutil.rmtree(workdir, ignore_errors=True)
    for r in rows:
        r["rerun"] = rerun
    return rows


def _measure(children, ns, executor_kind, rate, seconds, all_outputs, node_env, passthrough_raw,
             staggered, rerun="off", workdir=None, traced=None) -> list[dict]:
    """One round. ``traced`` ({"arms": n, "gc": "on"|"off", "params": [...]}): the node runs as
    node_trace.py (its class with per-callback timestamps; n nodes in one executor), its rows get
    the trace's tail analysis."""
    import rclpy
    from rclpy.experimental import EventsExecutor
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from ledyn_ros.experiments.supervisor import command

    def role(name, *args):
        return children.start(name, [sys.executable, str(HERE), "--role", name, "--ns", ns, *args],
                              stdout=subprocess.PIPE, text=True).proc

    sink_args, viewer = rerun_args(rerun, workdir)
    arms = traced["arms"] if traced else 1
    spaces = [ns] if arms == 1 else [f"{ns}/arm{k}" for k in range(1, arms + 1)]
    paths = [f"{space}/inverse_dynamics" for space in spaces]
    trace_path = workdir / "trace.json"
    if viewer is not None:                           # a real viewer process, listening before the node starts
        children.start("viewer", viewer, stdout=subprocess.DEVNULL)
        port = int(viewer[viewer.index("--port") + 1])
        end = time.monotonic() + 30
        while time.monotonic() < end:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                time.sleep(0.1)
    if traced:
        node_cmd = [sys.executable, str(HERE), "--role", "node", "--ns", ns, "--arms", str(arms),
                    "--executor-kind", executor_kind, "--trace-file", str(trace_path),
                    "--node-gc", traced["gc"], *(f"--node-param={p}" for p in traced["params"])]
    else:
        node_cmd = command("inverse_dynamics", "--ros-args", "-r", f"__ns:={ns}", "-p", f"executor:={executor_kind}",
                           *sink_args, "--log-level", "warn")
    procs = {
        "node": children.start("node", node_cmd, stdout=None, env=node_env).proc,
        "passthrough": role("passthrough", "--executor-kind", executor_kind,
                            *(["--passthrough-raw"] if passthrough_raw else []),
                            *(["--pt-topic", PASSTHROUGH_INPUT] if staggered else [])),
    }
    if all_outputs:
        procs["counter"] = role("counter", "--node-paths", *paths)
    rclpy.init()
    sink = rclpy.create_node("bench_sink")
    # (receive time, stamp) in ns, in flat int arrays: no object the cyclic GC would walk
    received = {path: (array.array("q"), array.array("q")) for path in paths + ["passthrough"]}

    def on(kind):
        rx, st = received[kind]

        def record(data):
            rx.append(time.time_ns())
            # raw CDR: the stamp is the message's first field, after the 4-byte encapsulation header
            sec, nanosec = STAMP.unpack_from(data, 4)
            st.append(sec * NS_PER_S + nanosec)
        return record
    # a deep reader history: a stall of this measuring process must not count as a loss
    deep = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5000, reliability=ReliabilityPolicy.RELIABLE)
    for path in paths:
        sink.create_subscription(JointState, f"{path}/total", on(path), deep, raw=True)
    sink.create_subscription(JointState, f"{ns}/passthrough/total", on("passthrough"), deep, raw=True)
    ex = EventsExecutor()
    ex.add_node(sink)
    end = time.monotonic() + 60
    while time.monotonic() < end and not all(
            sink.count_publishers(f"{path}/total") for path in paths + [f"{ns}/passthrough"]):
        ex.spin_once(timeout_sec=0.05)
    pub = role("pub", "--rate", str(rate), "--seconds", str(seconds), "--subscribers", "2",
               *(["--input", "staggered"] if staggered else []))
    cpu0, cpu1 = None, {}
    gc.collect()
    gc.freeze()
    gc.disable()
    while pub.poll() is None:
        ex.spin_once(timeout_sec=0.01)
        if cpu0 is None and any(rx for rx, _ in received.values()):
            cpu0 = {k: cpu_seconds(p.pid) for k, p in procs.items()}
            cpu0["publisher"], cpu0["measurer"] = cpu_seconds(pub.pid), time.process_time()
            wall0 = time.monotonic()
        if cpu0 is not None and "publisher" not in cpu1 and time.monotonic() - wall0 > 0.9 * seconds:
            cpu1["publisher"] = cpu_seconds(pub.pid)          # before it ends; over a shorter window
            pub_wall = time.monotonic() - wall0
    cpu1.update({k: cpu_seconds(p.pid) for k, p in procs.items()}, measurer=time.process_time())
    wall = time.monotonic() - wall0
    load = {k: round(100.0 * (cpu1[k] - cpu0[k]) / (pub_wall if k == "publisher" else wall), 1)
            for k in cpu1}
    info = json.loads(pub.stdout.read().strip().splitlines()[-1])
    t_end = time.monotonic() + 1.5                  # the last answers, and a diagnostics period
    while time.monotonic() < t_end:
        ex.spin_once(timeout_sec=0.01)
    gc.enable()
    for c in children.children:
        if c.name != "pub":
            children.send(c, signal.SIGINT)
    other, pass_received, pass_threads = {}, None, None
    for k, p in procs.items():
        if k == "counter":
            out, _ = p.communicate(timeout=10)
            other = json.loads(out.strip().splitlines()[-1])
        elif k == "passthrough":
            out, _ = p.communicate(timeout=10)
            pass_report = json.loads(out.strip().splitlines()[-1])
            pass_received, pass_threads = pass_report["received"], pass_report["threads_cpu_s"]
        else:
            p.wait(timeout=10)
    sink.destroy_node()
    rclpy.try_shutdown()

    trace = json.loads(trace_path.read_text()) if traced else None
    rows = []
    for path in ["passthrough"] + paths:
        kind = "passthrough" if path == "passthrough" else "node"
        name = kind if arms == 1 or kind == "passthrough" else f"node {path.split('/')[-2]}"
        rxs, stamps = received[path]
        got = {stamp: rx for rx, stamp in zip(rxs, stamps) if info["first"] <= stamp <= info["last"]}
        lat = sorted((rx - stamp) * 1e-6 for stamp, rx in got.items())
        # samples that reached the process (the rest were lost on the way in)
        if kind == "passthrough":
            process_received = pass_received
        elif trace is not None:
            space = path.rsplit("/", 1)[0]
            process_received = sum(1 for i in range(0, len(trace["nodes"][space]["samples"]), 5)
                                   if info["first"] <= trace["nodes"][space]["samples"][i] <= info["last"])
        else:
            process_received = other.get(path, {}).get("node_received")
        row = {"executor": executor_kind, "process": name, "all_outputs_subscribed": all_outputs,
               "passthrough": "raw" if passthrough_raw else "typed",
               "input": "staggered" if staggered else "shared",
               "other_outputs_received": other.get(path) if kind == "node" else None,
               "process_received": process_received,
               "sent": info["sent"], "received": len(got),
               "lost": info["sent"] - len(got), "p50_ms": percentile(lat, 50),
               "p99_ms": percentile(lat, 99), "max_ms": lat[-1] if lat else float("nan"),
               "cpu_pct": 100.0 * (cpu1[kind] - cpu0[kind]) / wall,     # the whole process, all arms
               "run_cpu_pct": load}
        if kind == "passthrough":
            row["threads_cpu_s"] = pass_threads
        if traced and kind == "node":
            row.update(arm=path, arms=arms, node_gc=traced["gc"], node_params=traced["params"],
                       tail=node_trace.tail_causes(trace, path.rsplit("/", 1)[0], got, info["first"], info["last"]))
        rows.append(row)
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--role", choices=("driver", "pub", "passthrough", "counter", "node"), default="driver")
    ap.add_argument("--total-only", action="store_true",
                    help="subscribe to ~/total only (the node then skips serialising its other outputs); "
                         "the same as --outputs total")
    ap.add_argument("--outputs", nargs="+", choices=("all", "total"), default=["all"],
                    help="which outputs are subscribed, each configuration in turn in every round: all "
                         "(a counting process takes the five besides ~/total) or total (only ~/total)")
    ap.add_argument("--ns", default="/bench")
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--subscribers", type=int, default=2)
    ap.add_argument("--executor-kind", default="events")
    ap.add_argument("--executors", nargs="+", default=["events", "single_threaded"])
    ap.add_argument("--rounds", type=int, default=3,
                    help="independent runs per executor (the machines are shared: the summary takes medians)")
    ap.add_argument("--nice", type=int, default=0,
                    help="nice value for all benchmark processes (e.g. -10 on a shared machine; needs root)")
    ap.add_argument("--node-async", action="store_true",
                    help="run the node (only) with RMW_FASTRTPS_PUBLICATION_MODE=ASYNCHRONOUS")
    ap.add_argument("--passthrough-raw", action="store_true",
                    help="the pass-through takes and republishes raw CDR bytes (a lower floor than "
                         "an ordinary rclpy node, which converts messages)")
    ap.add_argument("--input", choices=("shared", "staggered"), default="shared",
                    help="shared: node and pass-through read one joint_states topic (they wake together "
                         "and compete for the CPUs); staggered: one topic each, half a period apart")
    ap.add_argument("--pt-topic", default="joint_states", help=argparse.SUPPRESS)
    ap.add_argument("--rerun", nargs="+", default=["off"], metavar="CONFIG",
                    help="node configurations run in turn in every round: off (no sink), save (rerun:=save:), "
                         "connect (rerun:=connect: to a real viewer process, `rerun --save`), the last two "
                         "with an optional @HZ for rerun_max_rate, e.g. off save connect connect@100; "
                         "anything but 'off' alone writes results/node_rerun.json")
    ap.add_argument("--trace", action="store_true",
                    help="run the node as benchmarks/node_trace.py (the node's class with per-callback "
                         "timestamps and GC passes recorded) and print where its tail goes")
    ap.add_argument("--arms", type=int, default=1,
                    help="with --trace: this many nodes (arm1, arm2, ...) in one process and executor, "
                         "all on the one joint_states input")
    ap.add_argument("--node-gc", choices=("on", "off"), default="on",
                    help="with --trace: off = the node's cyclic garbage collector disabled")
    ap.add_argument("--node-param", action="append", default=[], metavar="NAME:=VALUE",
                    help="with --trace: a parameter of the node(s), e.g. diagnostics_period:=60")
    ap.add_argument("--trace-file", help=argparse.SUPPRESS)
    ap.add_argument("--node-paths", nargs="+", help=argparse.SUPPRESS)
    ap.add_argument("--out", help="write the results here (default: benchmarks/results/node.json, node_trace.json "
                                  "with --trace and its options, node_rerun.json with --rerun)")
    ap.add_argument("--no-write", action="store_true", help="print only, do not write results/node.json")
    a = ap.parse_args(argv)
    if a.role == "passthrough":
        return run_passthrough(a.ns, a.executor_kind, a.passthrough_raw, a.pt_topic)
    if a.role == "counter":
        return run_counter(a.ns, a.node_paths)
    if a.role == "node":
        return node_trace.run(a.ns, a.arms, a.trace_file, a.executor_kind, a.node_gc, a.node_param)
    if a.role == "pub":
        return run_publisher(a.ns, a.rate, a.seconds, a.subscribers, a.input == "staggered")

    if a.nice:
        # before any thread or child exists: every process and thread of the run inherits it
        os.nice(a.nice)
    outputs_configs = ["total"] if a.total_only else a.outputs
    for config in a.rerun:
        rerun_args(config, ROOT)                      # a bad configuration stops here, before any run
    traced = a.trace or a.arms > 1 or a.node_gc == "off" or bool(a.node_param)
    rows = []
    for rnd in range(1, a.rounds + 1):
        for kind in a.executors:
            for config, outputs in [(c, o) for c in a.rerun for o in outputs_configs]:   # alternating within each round
                before = machine_noise()
                got = one_run(kind, a.rate, a.seconds, all_outputs=outputs == "all",
                              node_env={"RMW_FASTRTPS_PUBLICATION_MODE": "ASYNCHRONOUS"} if a.node_async else None,
                              passthrough_raw=a.passthrough_raw, staggered=a.input == "staggered", rerun=config,
                              traced={"arms": a.arms, "gc": a.node_gc, "params": a.node_param} if traced else None)
                noise = machine_noise(before)
                for r in got:
                    r.update(round=rnd, **noise)
                rows += got
    header = (f"{'round':<7}{'executor':<16}{'read':<7}{'process':<13}{'sent':>7}{'lost':>6}{'lost in':>9}{'p50 ms':>9}"
              f"{'p99 ms':>9}{'max ms':>9}{'CPU %':>8}")
    print(header)
    print("-" * len(header))
    for r in rows:
        lost_in = r["sent"] - r["process_received"] if r["process_received"] is not None else "?"
        print(f"{r['round']:<7}{r['executor']:<16}{'all' if r['all_outputs_subscribed'] else 'total':<7}{r['process']:<13}{r['sent']:>7}{r['lost']:>6}{lost_in:>9}"
              f"{r['p50_ms']:>9.3f}{r['p99_ms']:>9.3f}{r['max_ms']:>9.3f}{r['cpu_pct']:>8.1f}")
    print("lost: samples whose ~/total never reached the measuring process; lost in: of them, those "
          "the node (or pass-through) never received (?: not known, no counter with only ~/total read)")
    for r in rows:
        if r.get("threads_cpu_s") and traced:
            print(f"round {r['round']} pass-through CPU s by thread {r['threads_cpu_s']}")
        if r.get("tail", {}).get("samples"):
            t = r["tail"]
            print(f"round {r['round']} {r['process']} tail (latency >= p99 {t['p99_ms']:.3f} ms, {t['tail']} samples): "
                  f"medians ms {t['tail_median_ms']} (all samples: {t['all_median_ms']}); of the tail behind the "
                  f"previous callback {t['tail_behind_previous']}, during a GC pass {t['tail_gc']}, during "
                  f"diagnostics {t['tail_diagnostics']} (longest diagnostics callback {t['diagnostics_ms_max']:.3f} ms); GC passes by generation {t['gc_passes_by_generation']}, "
                  f"longest {t['gc_ms_max']:.3f} ms; CPU s by thread {t['threads_cpu_s']}")
    summary = {}
    nodes = sorted({r["process"] for r in rows if r["process"] != "passthrough"})
    for kind, config, outputs, proc in [(k, c, o, n) for k in a.executors for c in a.rerun
                                        for o in outputs_configs for n in nodes]:
        runs = [(pt, nd) for pt, nd in zip(*(
            [r for r in rows if r["executor"] == kind and r["rerun"] == config and r["process"] == p
             and r["all_outputs_subscribed"] == (outputs == "all")]
            for p in ("passthrough", proc)))]
        label = kind if a.rerun == ["off"] else f"{kind} rerun={config}"
        label += "" if len(outputs_configs) == 1 else f" {outputs}-subscribed"
        label += "" if proc == "node" else f" {proc}"
        for pt, nd in runs:
            print(f"round {pt['round']} {label}: node/pass-through p50 x{nd['p50_ms'] / pt['p50_ms']:.2f}, "
                  f"p99 x{nd['p99_ms'] / pt['p99_ms']:.2f}; load {pt['load_avg_1min']:.1f}, steal {pt['steal_pct']:.1f} %, CPU pressure "
                  f"{pt['cpu_pressure_pct']:.1f} %; CPU % of each process: "
                  + ", ".join(f"{k} {v}" for k, v in pt["run_cpu_pct"].items()))
        med = statistics.median
        summary[label] = {
            "rounds": len(runs),
            "median_p50_ratio": med(nd["p50_ms"] / pt["p50_ms"] for pt, nd in runs),
            "median_p99_ratio": med(nd["p99_ms"] / pt["p99_ms"] for pt, nd in runs),
            "median_node_p50_ms": med(nd["p50_ms"] for _, nd in runs),
            "median_node_p99_ms": med(nd["p99_ms"] for _, nd in runs),
            "median_passthrough_p99_ms": med(pt["p99_ms"] for pt, _ in runs),
            "node_lost": [nd["lost"] for _, nd in runs],
            "passthrough_lost": [pt["lost"] for pt, _ in runs],
            "median_node_cpu_pct": med(nd["cpu_pct"] for _, nd in runs),
        }
        sm = summary[label]
        if config != "off" and "off" in a.rerun:
            # against the same executor's node without the sink, in the same round
            off = {r["round"]: r for r in rows if r["executor"] == kind and r["rerun"] == "off"
                   and r["process"] == "node" and r["all_outputs_subscribed"] == (outputs == "all")}
            pairs = [(nd, off[nd["round"]]) for _, nd in runs if nd["round"] in off]
            sm["median_p50_vs_off"] = med(nd["p50_ms"] / o["p50_ms"] for nd, o in pairs)
            sm["median_p99_vs_off"] = med(nd["p99_ms"] / o["p99_ms"] for nd, o in pairs)
            sm["median_cpu_vs_off"] = med(nd["cpu_pct"] / o["cpu_pct"] for nd, o in pairs)
            print(f"{label} against rerun=off, median of {len(pairs)} rounds: p50 x{sm['median_p50_vs_off']:.2f}, "
                  f"p99 x{sm['median_p99_vs_off']:.2f}, CPU x{sm['median_cpu_vs_off']:.2f}")
        print(f"{label}, median of {len(runs)} rounds: p50 x{sm['median_p50_ratio']:.2f}, "
              f"p99 x{sm['median_p99_ratio']:.2f}, node p99 {sm['median_node_p99_ms']:.2f} ms, "
              f"lost node {sm['node_lost']} pass-through {sm['passthrough_lost']}")
    if not a.no_write:
        results = Path(a.out).resolve() if a.out else RESULTS if a.rerun == ["off"] and not traced else \
            RESULTS_TRACE if traced else RESULTS_RERUN
        results.parent.mkdir(parents=True, exist_ok=True)
        results.write_text(json.dumps({
            "command": "scripts/netns-run .venv/bin/python benchmarks/bench_node.py "
                       + " ".join(argv if argv is not None else sys.argv[1:]),
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "machine": {"cpus": os.cpu_count(), "load_avg_1min_at_end": os.getloadavg()[0],
                        "python": platform.python_version()},
            "rate_hz": a.rate, "seconds": a.seconds, "nice": a.nice, "node_async": a.node_async,
            "outputs_subscribed": outputs_configs, "passthrough_raw": a.passthrough_raw,
            "summary": summary, "rows": rows}, indent=2) + "\n")
        print(f"wrote {results.relative_to(ROOT) if results.is_relative_to(ROOT) else results}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
