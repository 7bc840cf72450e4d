"""Which command terms keep the live loop stable: the sim arm, the node and the reference of
``ledyn_live`` at a given speed scale, with the node driven by the reference (ledyn_live's wiring)
and by the arm's measured ``joint_states`` with several ``command_terms``.

    scripts/netns-run .venv/bin/python benchmarks/live_stability.py [--seconds 20] [--speed-scale 2]
                                                                     [--rounds 1] [--no-write]

For each wiring and round: the three processes in a namespace of their own, run for --seconds; the
sim's divergences (MuJoCo blow-ups, each followed by a reset), the node's computed / received
states and rejections, and the RMS and max of the arm's tracking error q_ref − q over the run.
Prints a table and writes benchmarks/results/live_stability.json (--no-write: not).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve()
ROOT = HERE.parents[1]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "benchmarks" / "results" / "live_stability.json"
WIRINGS = {
    "reference, all three": ("reference", None),
    "joint_states, gravity": ("joint_states", ["gravity"]),
    "joint_states, coriolis + gravity": ("joint_states", ["coriolis", "gravity"]),
    "joint_states, all three": ("joint_states", ["inertial", "coriolis", "gravity"]),
}


def one_run(wiring: str, seconds: float, speed_scale: float, model: str, k: int) -> dict:
    from ledyn_ros.dynamics import load_model
    from ledyn_ros.experiments.live import Monitor, plan
    from ledyn_ros.experiments.supervisor import Supervisor, command

    state_source, terms = WIRINGS[wiring]
    ns = f"/stab_{os.getpid()}_{k}"
    children = Supervisor(ROOT / "out" / "live_stability" / ns.strip("/"))
    monitor = None
    try:
        for p in plan(model, speed_scale, ns=ns, state_source=state_source, command_terms=terms):
            children.start(p.executable, command(p.executable, *p.ros_args(ns)))
        monitor = Monitor(load_model(model), ns=ns)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not (monitor.err_n and "node" in monitor.diag):
            monitor.spin(0.1)                       # up: the sim publishes, the node reports
        monitor.err_sq, monitor.err_n, monitor.err_max = 0.0, 0, 0.0
        base = dict(monitor.diag.get("node", {}))
        monitor.spin(seconds)
        node, sim = monitor.diag.get("node", {}), monitor.diag.get("sim", {})
        src = f"received.{state_source}"
        received = int(node.get(src, 0)) - int(base.get(src, 0))
        computed = int(node.get("computed_total", 0)) - int(base.get("computed_total", 0))
        return {"wiring": wiring, "seconds": seconds, "speed_scale": speed_scale, "model": model,
                "divergences": int(sim.get("divergences", "0")),          # since the sim started
                "received": received, "computed": computed,
                "rejected": int(node.get("rejected_total", 0)) - int(base.get("rejected_total", 0)),
                "rejected_by_reason": {k.removeprefix("rejected."): v for k, v in node.items()
                                       if k.startswith("rejected.")},
                "tracking_rms_rad": math.sqrt(monitor.err_sq / monitor.err_n) if monitor.err_n else math.nan,
                "tracking_max_rad": monitor.err_max,
                "sim_real_time_factor": sim.get("real_time_factor"),
                "sim_rate_hz": sim.get("publish_rate_achieved_hz")}
    finally:
        if monitor is not None:
            monitor.close()
        children.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--speed-scale", type=float, default=2.0)
    ap.add_argument("--model", default="puma560")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--wirings", nargs="+", choices=list(WIRINGS), default=list(WIRINGS))
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    import rclpy
    from rclpy.signals import SignalHandlerOptions
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    rows = []
    try:
        k = 0
        for rnd in range(1, a.rounds + 1):
            for w in a.wirings:               # alternating wirings within each round
                k += 1
                r = one_run(w, a.seconds, a.speed_scale, a.model, k)
                r["round"] = rnd
                rows.append(r)
                print(f"round {rnd} {w:<34} divergences {r['divergences']:>3}  computed {r['computed']:>6} of "
                      f"{r['received']:>6}  rejected {r['rejected']:>6}  tracking RMS {r['tracking_rms_rad']:.2e} "
                      f"max {r['tracking_max_rad']:.2e} rad  sim {r['sim_rate_hz']} Hz", flush=True)
    finally:
        rclpy.try_shutdown()
    if not a.no_write:
        RESULTS.parent.mkdir(parents=True, exist_ok=True)
        RESULTS.write_text(json.dumps({
            "command": "scripts/netns-run .venv/bin/python benchmarks/live_stability.py "
                       + " ".join(argv if argv is not None else sys.argv[1:]),
            "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
            "machine": {"cpus": os.cpu_count(), "load_avg_1min_at_end": os.getloadavg()[0]},
            "rows": rows}, indent=2) + "\n")
        print(f"wrote {RESULTS.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
