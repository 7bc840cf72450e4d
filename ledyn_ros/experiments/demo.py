"""``make demo``: the report's experiment end to end, over real ROS 2 topics on loopback.

For each arm (Stanford, PUMA 560), one after the other (the node runs one model at a time):
the MuJoCo sim arm, the inverse-dynamics node (state_source=reference, payload_model=paper,
recording a bag and a Rerun .rrd) and the sweep of the report's operating points through it; then
the offline script turns the bags into Tables 2-4 beside the published ones, and the demo checks
them against the core's own tables.

    make demo                      # = scripts/netns-run .venv/bin/python -m ledyn_ros.experiments.demo
    python -m ledyn_ros.experiments.demo --arms stanford --speeds 0.5,3.0 --out out/small

Every child runs in its own process group; on exit, Ctrl-C or SIGTERM each group gets SIGINT,
then SIGTERM, then SIGKILL, with timeouts, so nothing is left behind.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

from ..dynamics.report_points import ARMS, LOADS, OPERATING_V
from .supervisor import ChildTimeout, Supervisor, command, interrupt_on_signals, parsed_args

TIME_BUDGET_S = 165.0              # the whole demo stays under three minutes
CLOSED_LOOP_MIN_S = 30.0
NETNS_RUN = Path(__file__).resolve().parents[2] / "scripts" / "netns-run"


class DemoError(RuntimeError):
    pass


# ----------------------------------------------------------------------------------- the pipeline

@dataclass
class ArmRun:
    arm: str
    bag: Path | None = None
    rrd: Path | None = None
    sim_rrd: Path | None = None
    sweep_csv: Path | None = None
    sweep_line: str = ""
    seconds: float = 0.0


@dataclass
class DemoResult:
    out_dir: Path
    runs: list[ArmRun] = field(default_factory=list)
    tables_dir: Path | None = None
    table_files: list[Path] = field(default_factory=list)
    offline_rrd: list[Path] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)
    bag_rows: list[dict] = field(default_factory=list)
    core_rows: list[dict] = field(default_factory=list)
    max_table_diff: float = math.nan
    closed_loop: str = "not run"
    closed_loop_files: list[Path] = field(default_factory=list)
    seconds: float = 0.0


def _newest_bag(bag_dir: Path, before: set) -> Path | None:
    """The bag the node created in ``bag_dir`` (a folder with metadata.yaml, or an .mcap)."""
    found = [p for p in bag_dir.iterdir() if p not in before and (p.is_dir() or p.suffix == ".mcap")]
    return max(found, key=lambda p: p.stat().st_mtime) if found else None


def run_arm(children: Supervisor, arm: str, out_dir: Path, bag_root: Path, speeds, loads,
            with_sim: bool, log=print, timeout_s: float = 60.0) -> ArmRun:
    """Sim arm + node + sweep for one arm; the node's bag and .rrd are closed when it returns."""
    t0 = time.monotonic()
    run = ArmRun(arm)
    bag_dir = bag_root / arm
    bag_dir.mkdir(parents=True, exist_ok=True)
    before = set(bag_dir.iterdir())
    run.rrd = out_dir / f"{arm}.rrd"
    run.sweep_csv = out_dir / f"sweep_{arm}.csv"
    started = []
    if with_sim:
        # the sim follows the sweep's reference with the node's feed-forward; 100 Hz keeps the
        # bag (the node records every joint_states it hears) and the 2 cores' load small
        started.append(children.start("sim_arm", command(
            "sim_arm", "--ros-args", "-p", f"model:={arm}", "-p", "publish_rate:=100.0",
            "-p", f"rerun:=save:{out_dir / f'sim_{arm}.rrd'}",
            "-r", "effort_command:=/inverse_dynamics/effort_command"), f"sim_arm_{arm}"))
        run.sim_rrd = out_dir / f"sim_{arm}.rrd"
    node = children.start("inverse_dynamics", command(
        "inverse_dynamics", "--ros-args", "-p", f"model:={arm}", "-p", "state_source:=reference",
        "-p", "payload_model:=paper", "-p", "record:=true", "-p", f"bag_dir:={bag_dir}",
        "-p", f"rerun:=save:{run.rrd}", "-p", "diagnostics_period:=0.2"), f"inverse_dynamics_{arm}")
    started.append(node)
    try:
        sweep = children.start("paper_sweep", command(
            "paper_sweep", "--model", arm, "--speeds", ",".join(f"{v:g}" for v in speeds),
            "--loads", ",".join(f"{x:g}" for x in loads), "--timeout", f"{timeout_s / 2:g}",
            "--out", str(run.sweep_csv), *(["--wait-joint-states"] if with_sim else [])),
            f"paper_sweep_{arm}")
        deadline = time.monotonic() + timeout_s
        while sweep.proc.poll() is None:          # the sweep, unless a process it needs dies first
            for c in started:
                if c.proc.poll() is not None:
                    children.stop(sweep)
                    raise DemoError(f"{c.name} for {arm} exited ({c.proc.returncode}) during the sweep; "
                                    f"log {c.log_path}:\n{c.tail()}")
            if time.monotonic() > deadline:
                children.stop(sweep)
                raise DemoError(f"paper_sweep for {arm} did not finish within {timeout_s:g} s; "
                                f"log {sweep.log_path}:\n{sweep.tail()}")
            time.sleep(0.05)
        text = sweep.log_path.read_text(errors="replace")
        if sweep.proc.returncode != 0:
            raise DemoError(f"paper_sweep for {arm} failed (exit {sweep.proc.returncode}):\n{text}\n"
                            f"node log {node.log_path}:\n{node.tail()}")
        run.sweep_line = next((ln for ln in reversed(text.splitlines()) if "operating points" in ln), "")
    finally:
        for child in reversed(started):          # SIGINT: the node closes its bag and .rrd
            children.stop(child)
    if node.proc.returncode not in (0, -signal.SIGINT, 130):
        log(f"demo: warning: the node for {arm} exited with {node.proc.returncode}; log {node.log_path}")
    run.bag = _newest_bag(bag_dir, before)
    if run.bag is None:
        raise DemoError(f"the node wrote no bag in {bag_dir}; log {node.log_path}:\n{node.tail()}")
    run.seconds = time.monotonic() - t0
    return run


def read_table_csv(path: Path) -> list[dict]:
    """Rows table,load_kg,arm,v,E1..E6 of a tables CSV (the offline script's, or paper.rows_to_csv)."""
    lines = [ln for ln in Path(path).read_text().splitlines() if ln and not ln.startswith("#")]
    rows = []
    for r in csv.DictReader(lines):
        try:
            rows.append({"table": int(float(r["table"])), "load_kg": float(r["load_kg"]), "arm": r["arm"],
                         "v": float(r["v"]), **{f"E{i}": float(r[f"E{i}"]) for i in range(1, 7)
                                                if r.get(f"E{i}") not in (None, "")}})
        except (KeyError, ValueError):
            continue
    return rows


def compare_rows(bag_rows, core_rows) -> float:
    """Largest |bag − core| over the cells both have; inf when a core cell has no bag cell."""
    idx = {(r["arm"], r["table"], r["v"]): r for r in bag_rows}
    worst = 0.0
    for r in core_rows:
        b = idx.get((r["arm"], r["table"], r["v"]))
        if b is None:
            return math.inf
        for k in (f"E{i}" for i in range(1, 7)):
            if k in r:
                if k not in b:
                    return math.inf
                worst = max(worst, abs(b[k] - r[k]))
    return worst


def bag_paper_rows(bags) -> list[dict]:
    """Rows of Tables 2-4 from the bags, full precision, by the offline script's own analysis
    (its CSVs round to 6 digits; the check against the core is to 1e-9)."""
    from ..analysis.cli import analyse_bag
    rows = []
    for bag in bags:
        _, run = analyse_bag(bag, progress=False)
        rows += run.paper_rows()
    return rows


def run_demo(out_dir: Path, arms=ARMS, speeds=None, loads=None, bag_root: Path | None = None,
             with_sim: bool = True, closed_loop: bool = True, log=print,
             children: Supervisor | None = None) -> DemoResult:
    from ..analysis import paper
    speeds = tuple(OPERATING_V if speeds is None else speeds)
    loads = tuple(LOADS if loads is None else loads)
    t0 = time.monotonic()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    bag_root = Path(bag_root) if bag_root is not None else Path("bags") / out_dir.name
    children = children or Supervisor(out_dir / "logs")
    result = DemoResult(out_dir)
    for arm in arms:
        log(f"demo: {arm}: sim arm{' ' if with_sim else ' (off) '}+ node + sweep of "
            f"{len(speeds)} speeds x {len(loads)} loads ...")
        run = run_arm(children, arm, out_dir, bag_root, speeds, loads, with_sim, log)
        result.runs.append(run)
        log(f"demo: {arm}: {run.sweep_line.removeprefix('paper_sweep: ')} ({run.seconds:.1f} s)")

    # the offline script on the recorded bags: the tables beside the published ones, CSV/Markdown,
    # figures, and the recorded split as an offline .rrd (sent as columns)
    result.tables_dir = out_dir / "tables"
    result.tables_dir.mkdir(parents=True, exist_ok=True)
    tables = children.run("ledyn_tables", command(
        "ledyn_tables", *[str(r.bag) for r in result.runs], "--out", str(result.tables_dir),
        "--rrd", str(out_dir / "offline.rrd"), "--no-progress"), 120.0)
    tables_text = tables.log_path.read_text(errors="replace")
    if tables.proc.returncode != 0:
        raise DemoError(f"ledyn_tables failed (exit {tables.proc.returncode}):\n{tables_text}")
    result.table_files = sorted(p for p in result.tables_dir.rglob("*") if p.suffix in (".csv", ".md"))
    result.figures = sorted(result.tables_dir.rglob("*.png"))
    result.offline_rrd = sorted(out_dir.glob("offline*.rrd"))

    # the check: the tables from the bags (full precision, the offline script's own analysis)
    # against the tables the core computes directly
    result.bag_rows = bag_paper_rows([r.bag for r in result.runs])
    arms_done = [r.arm for r in result.runs]
    core = [r for r in paper.compute_rows(arms=arms_done) if r["v"] in speeds and r["load_kg"] in loads]
    result.core_rows = core
    result.max_table_diff = compare_rows(result.bag_rows, core)
    (out_dir / "tables_from_core.csv").write_text(paper.rows_to_csv(core))
    log("")
    log(tables_text.rstrip())

    if closed_loop:
        budget = max(CLOSED_LOOP_MIN_S, TIME_BUDGET_S - (time.monotonic() - t0))
        result.closed_loop, result.closed_loop_files = run_closed_loop(children, out_dir, budget, log)
    result.seconds = time.monotonic() - t0
    return result


def run_closed_loop(children: Supervisor, out_dir: Path, timeout_s: float, log=print) -> tuple[str, list]:
    """The closed-loop experiment (``closed_loop --quick``: two sim arms, two nodes, with and without
    the Coriolis/centripetal feed-forward); stopped if it overruns."""
    cl_dir = out_dir / "closed_loop"
    cl_dir.mkdir(parents=True, exist_ok=True)
    log(f"\ndemo: closed loop (quick), at most {timeout_s:.0f} s ...")
    try:
        child = children.run("closed_loop", command("closed_loop", "--quick", "--out", str(cl_dir)), timeout_s)
    except ChildTimeout as e:
        log(f"demo: closed loop stopped: {e}")
        return f"stopped after {timeout_s:.0f} s (the demo's time budget)", []
    text = child.log_path.read_text(errors="replace")
    if child.proc.returncode != 0:
        log(f"demo: closed loop failed (exit {child.proc.returncode}); log {child.log_path}:\n{child.tail()}")
        return f"failed (exit {child.proc.returncode}), log {child.log_path}", []
    log("Closed loop: RMS tracking error with the full feed-forward and without the "
        "Coriolis/centripetal part:")
    log(text.rstrip())
    files = sorted(p for p in cl_dir.rglob("*") if p.suffix in (".png", ".csv", ".md", ".txt"))
    return f"ran, outputs in {cl_dir}", files


def report(result: DemoResult, log=print) -> None:
    log("")
    agree = result.max_table_diff
    log(f"Tables from the bags vs the core's own: max |Δ| = {agree:.3g} %"
        + ("  (agree to 1e-9)" if agree <= 1e-9 else "  (DISAGREE)"))
    log("Outputs:")
    for r in result.runs:
        log(f"  bag ({r.arm}):   {r.bag}")
        log(f"  rerun ({r.arm}): {r.rrd}   (open with: .venv/bin/rerun {r.rrd})")
        if r.sim_rrd is not None and r.sim_rrd.exists():
            log(f"  rerun (sim {r.arm}): {r.sim_rrd}")
    for p in result.offline_rrd:
        log(f"  rerun (offline, from the bags): {p}")
    for p in result.table_files:
        log(f"  table:  {p}")
    for p in result.figures:
        log(f"  figure: {p}")
    log(f"  closed loop: {result.closed_loop}")
    for p in result.closed_loop_files:
        log(f"    {p}")
    log(f"Finished in {result.seconds:.1f} s.")


def _floats(text: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not vals or not all(math.isfinite(v) and v >= 0 for v in vals):
        raise argparse.ArgumentTypeError(f"expected finite numbers >= 0, got {text!r}")
    return vals


def parse_args(argv):
    p = argparse.ArgumentParser(prog="ledyn_demo", description=__doc__.split("\n\n")[0])
    p.add_argument("--arms", default=",".join(ARMS), help="comma-separated arms (default stanford,puma560)")
    p.add_argument("--speeds", type=_floats, default=None, help="speeds v (default the report's 0.5..3.0)")
    p.add_argument("--loads", type=_floats, default=None, help="loads kg (default 0,1,2)")
    p.add_argument("--out", default=None, help="output folder (default out/demo_<time>)")
    p.add_argument("--bags", default=None, help="bag folder (default bags/<name of --out>)")
    p.add_argument("--no-sim", action="store_true", help="don't start the MuJoCo sim arm")
    p.add_argument("--no-closed-loop", action="store_true", help="skip the closed-loop experiment")
    a = p.parse_args(argv)
    a.arms = tuple(x.strip() for x in a.arms.split(",") if x.strip())
    if not a.arms:
        p.error("--arms: name at least one arm")
    return a


def ensure_netns(argv) -> None:
    """Every ROS process runs in a loopback-only namespace: re-exec through scripts/netns-run."""
    if os.environ.get("LEDYN_IN_NETNS") == "1":
        return
    if not NETNS_RUN.is_file():
        raise DemoError("not inside scripts/netns-run and the script is not found; run `make demo`")
    os.execv(str(NETNS_RUN), [str(NETNS_RUN), sys.executable, "-m", "ledyn_ros.experiments.demo", *argv])


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parsed_args(parse_args, argv)
    if isinstance(args, int):
        return args
    from ..dynamics import LedynError, load_model
    for arm in args.arms:
        try:
            load_model(arm)
        except (LedynError, OSError) as e:
            print(f"demo: --arms: {e}", file=sys.stderr)
            return 2
    try:
        ensure_netns(argv)
    except DemoError as e:
        print(f"demo: {e}", file=sys.stderr)
        return 2
    stamp = datetime.now(timezone.utc).strftime("%Y%m%d_%H%M%S")
    out_dir = Path(args.out) if args.out else Path("out") / f"demo_{stamp}"
    bag_root = Path(args.bags) if args.bags else Path("bags") / out_dir.name
    interrupt_on_signals()
    children = Supervisor(out_dir / "logs")
    try:
        result = run_demo(out_dir, args.arms, args.speeds, args.loads, bag_root,
                          with_sim=not args.no_sim,
                          closed_loop=not args.no_closed_loop, children=children)
        report(result)
        (out_dir / "demo.json").write_text(json.dumps({
            "bags": [str(r.bag) for r in result.runs], "rrd": [str(r.rrd) for r in result.runs],
            "tables": [str(p) for p in result.table_files], "figures": [str(p) for p in result.figures],
            "max_table_diff": result.max_table_diff, "seconds": result.seconds,
            "closed_loop": result.closed_loop,
            "closed_loop_files": [str(p) for p in result.closed_loop_files]}, indent=2))
        return 0 if result.max_table_diff <= 1e-9 else 1
    except KeyboardInterrupt:
        print("\ndemo: interrupted; stopping every process it started ...", file=sys.stderr)
        return 130
    except (DemoError, ChildTimeout) as e:
        print(f"demo: {e}", file=sys.stderr)
        return 1
    finally:
        interrupt_on_signals(ignore=True)       # the bounded cleanup: a second Ctrl-C must not cut it short
        children.stop_all()


if __name__ == "__main__":
    sys.exit(main())
