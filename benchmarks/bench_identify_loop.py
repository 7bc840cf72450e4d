"""The identification loop, live (issue 24 item 7): sim with the truth -> a recorded bag of excited
motion -> ``ledyn_identify`` -> the node on the identified URDF, against the same run on the
nominal one. The goal: the node on the identified URDF has >= 5x lower feed-forward error.

    scripts/netns-run .venv/bin/python benchmarks/bench_identify_loop.py [--train-seconds 60] \\
        [--eval-seconds 40] [--rounds 2] [--out benchmarks/results/identify_loop.json]

Runs the commands of doc/identify.md, "The loop, live", as a user does (each a child process, in a
scratch folder): ``python -m ledyn_ros.identify.simulate`` writes the truth (a UR5 of
example-robot-data, every inertial up to 30 % off, viscous and Coulomb friction on every joint) and
the nominal description (as shipped, no friction); ``python -m ledyn_ros.identify.excitation`` an
excitation for it; ``ledyn_live --truth-model`` runs the sim on the truth and the node on the nominal
model along the excitation, recording (``--train-seconds`` of wall time); ``ledyn_identify`` (with
``--reversal 0.3``, doc/identify.md says why) identifies from that bag; then, per round, in
alternating order, ``ledyn_live`` on the default sinusoids (other motion than the training) with the
node on the nominal and on the identified URDF (``--command-terms inertial coriolis gravity
friction`` both), each recorded, and ``python -m ledyn_ros.experiments.loop_compare`` compares the
pair: feed-forward error against the truth's needed torque, the PD loop's share, tracking error.
Written: the figures of every round, their medians, the ratios nominal / identified, the load
average before and after each run (the machine is shared: a loaded machine slows the sim's clock,
which the whole loop follows, so the figures are per sim time, not per wall time).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ledyn_ros.experiments.supervisor import command  # noqa: E402

UR5 = "ur_description/urdf/ur5_robot.urdf"
TERMS = ["--command-terms", "inertial", "coriolis", "gravity", "friction"]


def _run(argv, cwd, log) -> str:
    t0 = time.perf_counter()
    p = subprocess.run(argv, cwd=cwd, capture_output=True, text=True)
    log.append({"argv": argv[3:] if argv[1] == "-c" else argv[1:], "exit": p.returncode,
                "seconds": round(time.perf_counter() - t0, 1), "loadavg": os.getloadavg()})
    if p.returncode != 0:
        raise SystemExit(f"bench_identify_loop: {' '.join(argv[-6:])} exited {p.returncode}:\n"
                         f"{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return p.stdout


def module(name: str, *args: str) -> list:
    return [sys.executable, "-m", name, *args]


def live(model: str, bag_dir: str, seconds: float, *extra: str) -> list:
    return command("ledyn_live", "--model", model, "--truth-model", "ur5_truth.urdf", "--record",
                   "--bag-dir", bag_dir, "--duration", f"{seconds:g}", "--out", f"out/{bag_dir}", *extra)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--train-seconds", type=float, default=60.0, help="wall seconds of the excited run")
    ap.add_argument("--eval-seconds", type=float, default=40.0, help="wall seconds of each compared run")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--iterations", type=int, default=60, help="the excitation's optimiser iterations")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/identify_loop.json"))
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    if os.environ.get("LEDYN_IN_NETNS") != "1":
        print("bench_identify_loop: run it inside scripts/netns-run (it starts ROS processes)", file=sys.stderr)
        return 2
    log: list = []
    with tempfile.TemporaryDirectory(prefix="bench_identify_loop_") as tmp:
        d = Path(tmp)
        _run(module("ledyn_ros.identify.simulate", "--example", UR5, "--tip-link", "tool0",
                    "--truth-out", "ur5_truth.urdf", "--nominal-out", "ur5.urdf"), d, log)
        _run(module("ledyn_ros.identify.excitation", "--model", "ur5.urdf", "--tip-link", "tool0",
                    "--iterations", str(args.iterations), "--out", "ur5_excitation.yaml"), d, log)
        _run(live("ur5.urdf", "bags/live_train", args.train_seconds, "--excitation", "ur5_excitation.yaml"), d, log)
        identify = _run(command("ledyn_identify", "bags/live_train", "--model", "ur5.urdf", "--tip-link", "tool0",
                                "--reversal", "0.3", "--out", "ur5_live_identified.urdf",
                                "--json", "identify.json"), d, log)
        report = json.loads((d / "identify.json").read_text())
        rounds = []
        for r in range(args.rounds):
            order = ["nominal", "identified"] if r % 2 == 0 else ["identified", "nominal"]
            for name in order:
                model = "ur5.urdf" if name == "nominal" else "ur5_live_identified.urdf"
                _run(live(model, f"bags/live_{name}_{r}", args.eval_seconds, *TERMS), d, log)
            _run(module("ledyn_ros.experiments.loop_compare", "--truth", "ur5_truth.urdf",
                        f"nominal=bags/live_nominal_{r}", f"identified=bags/live_identified_{r}",
                        "--json", f"compare_{r}.json"), d, log)
            res = json.loads((d / f"compare_{r}.json").read_text())
            rounds.append(res)
            ratio = res["ratios"]["nominal/identified"]
            print(f"round {r + 1}: feed-forward error nominal/identified {ratio['feedforward_error_rms']:.3g}x, "
                  f"tracking {ratio['tracking_error_rms']:.3g}x; load {os.getloadavg()[0]:.2f}", flush=True)
    med = lambda key: statistics.median(x["ratios"]["nominal/identified"][key] for x in rounds)  # noqa: E731
    runs_med = {name: {k: statistics.median(x["runs"][name]["all_joints"][k] for x in rounds)
                       for k in rounds[0]["runs"][name]["all_joints"]} for name in ("nominal", "identified")}
    result = {
        "goal": "feed-forward error of the node on the identified URDF >= 5x lower than on the nominal one",
        "feedforward_error_ratio": med("feedforward_error_rms"),
        "feedback_effort_ratio": med("feedback_effort_rms"),
        "tracking_error_ratio": med("tracking_error_rms"),
        "medians": runs_med,
        "identify": {"base_parameters": report["base_parameters"], "condition_number": report["condition_number"],
                     "samples": report["samples"], "friction": report["friction"]},
        "identify_text": identify,
        "rounds": rounds,
        "settings": vars(args),
        "commands": log,
        "loadavg_range_1min": [min(c["loadavg"][0] for c in log), max(c["loadavg"][0] for c in log)],
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
    }
    print(f"feed-forward error, nominal / identified: {result['feedforward_error_ratio']:.3g}x (median of "
          f"{args.rounds}); the PD loop's effort {result['feedback_effort_ratio']:.3g}x; tracking error "
          f"{result['tracking_error_ratio']:.3g}x; load average {result['loadavg_range_1min']}")
    for name, m in runs_med.items():
        print(f"  {name}: feed-forward error {m['feedforward_error_rms']:.4g} N·m RMS, PD effort "
              f"{m['feedback_effort_rms']:.4g} N·m RMS, tracking error {m['tracking_error_rms']:.3g} rad RMS "
              f"({m['tracking_error_max']:.3g} max)")
    if not args.no_write:
        Path(args.out).write_text(json.dumps(result, indent=2, allow_nan=False) + "\n")
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
