"""The live loop in real time (issue 27): ``ledyn_live`` as a user runs it, measured from outside.

    scripts/netns-run .venv/bin/python benchmarks/bench_live.py [--seconds 30] [--rounds 3] [--quick]
                                                               [--only NAME ...] [--out FILE] [--no-write]

Each case starts ``ledyn_live`` (plus the case's options) as a child, reads its status lines (the
sim's diagnostics: real-time factor, sim time in the sim's wall time, slips) and measures every
process of the loop from ``/proc`` (user + system CPU time of the monitor, sim_arm, inverse_dynamics
and trajectory_publisher) over a window of ``--seconds`` that starts 6 s after the sim first
reported (start-up left out), then stops it with Ctrl-C. Per run:

- ``rtf``: sim time gained / wall time over the window (the sim's own clock: 1.0 is real time);
- ``slips``: the sim's slips counted in the window (after start-up);
- ``cpu``: per process and in total, % of one core over the window.

Cases (the goals of issue 27, run by default): ``defaults``; ``rerun_save`` (``--rerun save:FILE``);
``payload1`` (``--payload 1``); ``two_loops`` (two ``ledyn_live`` at once, each in a ROS domain of
its own: the worse RTF of the two and the sum of their CPU); ``one_process`` (``--one-process``: one
process, its CPU under ``one_process``); ``two_loops_one_process`` (two of those);
``rerun_save_one_process`` (``--one-process --rerun save:FILE``). With ``--only``: ``rate_<HZ>``
(``--publish-rate HZ``: where it breaks), ``rate_<HZ>_one_process``. Rounds alternate the cases;
each figure is the median over rounds. Prints the goals table (markdown; each case's goal and
whether its median meets it) and writes
``benchmarks/results/live.json`` (``--out`` elsewhere, ``--no-write`` not at all). ``--quick``: 8 s,
one round, defaults, two loops and two rates. ``--compare TREE``: every case also with the package
of TREE (e.g. ``git archive <commit> | tar -x -C TREE``), alternating within rounds. The machine's load average is recorded with every run.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

HERE = Path(__file__).resolve()
ROOT = HERE.parents[1]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "benchmarks" / "results" / "live.json"
WARMUP_S = 6.0                 # after the first status line with a real-time factor
START_TIMEOUT_S = 120.0        # for that first line (the node compiles its kernels at start-up)
SWEEP_HZ = (250, 1000, 2000, 4000, 8000)
STATUS = re.compile(r"^ledyn_live: +([\d.]+) s \| sim ([^,\s]+) Hz, real-time factor ([^,\s]+), divergences ([^,\s]+)"
                    r"(?:, slips ([^,\s]+), sim time ([^,\s]+) s in ([^,\s]+) s)?")
ROLES = {"ledyn_ros.ros.sim_arm_node": "sim_arm", "ledyn_ros.ros.inverse_dynamics_node": "inverse_dynamics",
         "ledyn_ros.ros.trajectory_publisher": "trajectory_publisher",
         "ledyn_ros.experiments.live": "monitor"}
CLK = os.sysconf("SC_CLK_TCK")


def cases(quick: bool) -> dict[str, list[str]]:
    c = {"defaults": [], "rerun_save": ["--rerun", "save:{tmp}/live.rrd"], "payload1": ["--payload", "1"],
         "two_loops": [], "one_process": ["--one-process"], "two_loops_one_process": ["--one-process"],
         "rerun_save_one_process": ["--one-process", "--rerun", "save:{tmp}/live.rrd"]}
    for hz in SWEEP_HZ:
        c[f"rate_{hz}"] = ["--publish-rate", str(hz)]
        c[f"rate_{hz}_one_process"] = ["--one-process", "--publish-rate", str(hz)]
    if quick:
        c = {k: v for k, v in c.items() if k in ("defaults", "two_loops", "rate_1000", "rate_4000")}
    return c


# the issue's goals per case: (real-time factor at least, what it says)
GOALS = {"defaults": (0.98, ">= 0.98, no slips"), "rerun_save": (0.95, ">= 0.95"), "payload1": (0.95, ">= 0.95"),
         "two_loops": (0.9, "each >= 0.9"), "one_process": (0.98, ">= 0.98 (as defaults)"),
         "two_loops_one_process": (0.9, "each >= 0.9"), "rerun_save_one_process": (0.95, ">= 0.95 (as rerun_save)")}
DEFAULT_CASES = ("defaults", "rerun_save", "payload1", "two_loops", "one_process", "two_loops_one_process",
                 "rerun_save_one_process")


def cpu_seconds(pid: int) -> float | None:
    """utime + stime of ``pid`` from /proc (None once it is gone)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / CLK


def role_of(pid: int) -> str | None:
    try:
        cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\x00", b" ").decode(errors="replace")
    except OSError:
        return None
    for module, role in ROLES.items():
        if f"from {module} import" in cmd:
            return "one_process" if role == "monitor" and "--one-process" in cmd else role
    return "other"


def tree(pid: int) -> list[int]:
    import psutil
    try:
        return [pid] + [p.pid for p in psutil.Process(pid).children(recursive=True)]
    except psutil.Error:
        return []


class Loop:
    """One ``ledyn_live`` child: its status lines, read on a thread."""

    def __init__(self, args: list[str], domain: int | None, out: Path, tree_root: Path = ROOT):
        from ledyn_ros.experiments.supervisor import Supervisor, command
        env = {"PYTHONUNBUFFERED": "1", "PYTHONPATH": str(tree_root)}
        if domain is not None:
            env["ROS_DOMAIN_ID"] = str(domain)
        self.sup = Supervisor(out, cwd=str(tree_root))     # python -c puts the cwd first on sys.path
        logs = [] if "--one-process" in args else ["--out", str(out)]     # one process: no child logs
        self.child = self.sup.start("ledyn_live", command("ledyn_live", *logs, *args),
                                    stdout=subprocess.PIPE, text=True, env=env)
        self.lines: list[tuple[float, re.Match]] = []
        self.text: list[str] = []
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self):
        for line in self.child.proc.stdout:
            self.text.append(line.rstrip())
            m = STATUS.match(line)
            if m:
                self.lines.append((time.monotonic(), m))

    def running(self) -> bool:
        return any(m.group(3) not in ("?", "") for _, m in self.lines)

    def status(self) -> re.Match | None:
        return self.lines[-1][1] if self.lines else None

    def finish(self) -> int:
        """Ctrl-C (ledyn_live stops its processes); its exit status."""
        rc = self.sup.stop(self.child)
        self.thread.join(timeout=5)
        self.sup.close()
        return rc


def _snapshot(loops):
    cpu = {}
    for k, lp in enumerate(loops):
        for pid in tree(lp.child.pid):
            s = cpu_seconds(pid)
            if s is not None:
                cpu[(k, pid)] = (role_of(pid), s)
    return time.monotonic(), cpu


def _sim(m: re.Match):
    """(sim time, the sim's wall time, slips) of a status line; Nones without them."""
    if m is None or m.group(7) is None or "?" in (m.group(6), m.group(7)):
        return None, None, None
    return float(m.group(6)), float(m.group(7)), int(m.group(5))


def one_run(name: str, args: list[str], seconds: float, k: int, variant: str = "new", tree_root: Path = ROOT) -> dict:
    n_loops = 2 if name.startswith("two_loops") else 1
    base_domain = int(os.environ.get("ROS_DOMAIN_ID", "0"))
    with tempfile.TemporaryDirectory(prefix="bench_live_") as tmp:
        argv = [a.replace("{tmp}", tmp) for a in args]
        loops = [Loop(argv, None if j == 0 else (base_domain + 17 * j) % 101 + 1,
                      Path(tmp) / f"loop{j}", tree_root) for j in range(n_loops)]
        t_start = time.monotonic()
        while time.monotonic() - t_start < START_TIMEOUT_S and not all(lp.running() for lp in loops):
            time.sleep(0.1)
        time.sleep(WARMUP_S)
        t0, cpu0 = _snapshot(loops)
        sim0 = [_sim(lp.status()) for lp in loops]
        time.sleep(seconds)
        t1, cpu1 = _snapshot(loops)
        sim1 = [_sim(lp.status()) for lp in loops]
        codes = [lp.finish() for lp in loops]
        load = os.getloadavg()
    wall = t1 - t0
    per_role: dict[str, float] = {}
    for key, (role, s1) in cpu1.items():
        if key in cpu0:
            per_role[role] = per_role.get(role, 0.0) + (s1 - cpu0[key][1]) / wall * 100
    rtfs, slips = [], []
    for (s0, a, sl0), (s1, b, sl1) in zip(sim0, sim1):
        if s0 is None or s1 is None or b <= a:
            rtfs.append(float("nan"))
            slips.append(-1)
        else:
            rtfs.append((s1 - s0) / (b - a))
            slips.append(sl1 - sl0)
    return {"case": name, "variant": variant, "tree": str(tree_root), "round": k, "args": args, "seconds": seconds, "window_s": round(wall, 2),
            "rtf": min(rtfs), "rtf_each": rtfs, "slips": max(slips), "cpu": {r: round(v, 1) for r, v in
                                                                           sorted(per_role.items())},
            "cpu_total": round(sum(per_role.values()), 1), "exit": codes, "loadavg": load,
            "tail": [ln for lp in loops for ln in lp.text[-3:]] if any(codes) else []}


def _collapse(raw: str, top: int = 30) -> str:
    """py-spy's raw (collapsed) stacks as two top-``top`` tables: self and inclusive samples per function."""
    own: dict[str, int] = {}
    incl: dict[str, int] = {}
    total = 0
    for line in raw.splitlines():
        stack, _, n = line.rpartition(" ")
        if not stack or not n.isdigit():
            continue
        n = int(n)
        total += n
        frames = [re.sub(r" \((/[^)]*/)?([^/)]+)\)", r" (\2)", f) for f in stack.split(";")]
        own[frames[-1]] = own.get(frames[-1], 0) + n
        for f in set(frames):
            incl[f] = incl.get(f, 0) + n
    out = [f"{total} samples"]
    for title, d in (("self", own), ("inclusive", incl)):
        out += ["", f"top {top} by {title} samples (% of all samples)"]
        for f, n in sorted(d.items(), key=lambda kv: -kv[1])[:top]:
            out.append(f"{100 * n / max(total, 1):6.1f} %  {f}")
    return "\n".join(out) + "\n"


def profile(out_dir: Path, seconds: float, args: list[str], native: bool, tree_root: Path = ROOT) -> int:
    """py-spy (record, 250 Hz, ``--gil``: only the thread holding the GIL, i.e. Python running — a
    wait inside rclpy's C++ executor or Fast DDS releases it and would otherwise count as busy) on
    every process of one ``ledyn_live`` run (the package of ``tree_root``), over the same window as a
    measured run; writes ``<role>.txt`` summaries in ``out_dir``."""
    import shutil
    spy = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="bench_live_prof_") as tmp:
        lp = Loop([a.replace("{tmp}", tmp) for a in args], None, Path(tmp) / "loop", tree_root)
        t_start = time.monotonic()
        while time.monotonic() - t_start < START_TIMEOUT_S and not lp.running():
            time.sleep(0.1)
        time.sleep(WARMUP_S)
        window = max(2, int(seconds))
        t0, cpu0 = _snapshot([lp])
        spies = {}
        for pid in tree(lp.child.pid):
            role = role_of(pid)
            if role in ROLES.values() or role == "one_process":
                cmd = [spy, "record", "--pid", str(pid), "--duration", str(window), "--rate", "250", "--gil",
                       "--format", "raw", "--output", f"{tmp}/{role}.raw"]
                spies[role] = subprocess.Popen(cmd + (["--native"] if native else ["--nonblocking"]),
                                               stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        for role, sp in spies.items():
            _, err = sp.communicate(timeout=window + 60)
            if sp.returncode:
                print(f"py-spy on {role}: exit {sp.returncode}: {err.strip()[-300:]}", file=sys.stderr)
        t1, cpu1 = _snapshot([lp])
        lp.finish()
        for role in spies:
            raw = Path(f"{tmp}/{role}.raw")
            if raw.exists():
                cpu = sum(s1 - cpu0[k][1] for k, (r, s1) in cpu1.items() if r == role and k in cpu0)
                head = (f"# {role}: py-spy record --rate 250 --gil {'--native' if native else '--nonblocking'}, "
                        f"{window} s of `ledyn_live {' '.join(args)}` after start-up ({tree_root}); CPU "
                        f"{100 * cpu / (t1 - t0):.1f} % of one core (all threads); load {os.getloadavg()[0]:.2f}\n"
                        "# samples of the thread holding the GIL only: % are of the time Python ran, of "
                        f"{250 * window} possible samples\n")
                (out_dir / f"{role}.txt").write_text(head + _collapse(raw.read_text()))
                print(f"wrote {out_dir / (role + '.txt')}")
    return 0


def median(xs):
    xs = [x for x in xs if x == x]
    return statistics.median(xs) if xs else float("nan")


def summarize(runs: list[dict]) -> list[dict]:
    by: dict[tuple, list[dict]] = {}
    for r in runs:
        by.setdefault((r["case"], r.get("variant", "new")), []).append(r)
    rows = []
    for (name, variant), rs in by.items():
        roles = sorted({role for r in rs for role in r["cpu"]})
        rows.append({"case": name, "variant": variant, "runs": len(rs), "rtf": median([r["rtf"] for r in rs]),
                     "slips": median([r["slips"] for r in rs]),
                     "cpu": {role: median([r["cpu"].get(role, 0.0) for r in rs]) for role in roles},
                     "cpu_total": median([r["cpu_total"] for r in rs]),
                     # CPU per second of sim time: what real time costs, whatever the load let the loop reach
                     "cpu_total_per_rtf": median([r["cpu_total"] / r["rtf"] for r in rs if r["rtf"] > 0]),
                     "loadavg_1min": [round(r["loadavg"][0], 2) for r in rs]})
    return rows


def table(rows: list[dict]) -> str:
    roles = ["sim_arm", "inverse_dynamics", "trajectory_publisher", "monitor", "one_process"]
    out = ["| case | code | RTF | goal | met | slips | " + " | ".join(f"{r} %" for r in roles)
           + " | total % | total % / RTF | load (1 min) |",
           "|---|---|---|---|---|---|" + "---|" * len(roles) + "---|---|---|"]
    for r in rows:
        low, said = GOALS.get(r["case"], (0.95, ">= 0.95 (where it breaks)"))
        met = "yes" if r["rtf"] >= low and (r["case"] != "defaults" or r["slips"] == 0) else "no"
        out.append(f"| {r['case']} | {r['variant']} | {r['rtf']:.3f} | {said} | {met} | {r['slips']:g} | "
                   + " | ".join(f"{r['cpu'].get(x, 0.0):.1f}" for x in roles)
                   + f" | {r['cpu_total']:.1f} | {r['cpu_total_per_rtf']:.1f} | {', '.join(map(str, r['loadavg_1min']))} |")
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=30.0, help="the measured window per run, s (default 30)")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="8 s, one round, four cases")
    ap.add_argument("--only", nargs="+", default=None, help="these cases only")
    ap.add_argument("--extra", nargs=argparse.REMAINDER, default=[], help="more ledyn_live options for every case")
    ap.add_argument("--profile", type=Path, default=None, metavar="DIR",
                    help="instead: py-spy profiles of every process of one defaults run, into DIR")
    ap.add_argument("--native", action="store_true", help="with --profile: native frames too")
    ap.add_argument("--compare", type=Path, default=None, metavar="TREE",
                    help="also run every case with the package from TREE (a checkout of the baseline), "
                         "alternating with this one within each round: same-run ratios")
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    if a.profile is not None:
        return profile(a.profile, a.seconds, a.extra, a.native, a.compare.resolve() if a.compare else ROOT)
    if a.quick:
        a.seconds, a.rounds = min(a.seconds, 8.0), 1
    todo = cases(a.quick)
    if not a.quick:
        todo = {n: v for n, v in todo.items() if n in DEFAULT_CASES}     # the goals; rate_* with --only
    if a.only:
        unknown = [n for n in a.only if n not in cases(False)]
        if unknown:
            ap.error(f"unknown case(s) {unknown}; cases: {list(cases(False))}")
        todo = {n: cases(False)[n] for n in a.only}
    if a.seconds < 4:
        ap.error("--seconds must be at least 4")
    runs = []
    variants = [("new", ROOT)] + ([("base", a.compare.resolve())] if a.compare else [])
    for k in range(a.rounds):
        for name, args in todo.items():
            for variant, tree_root in (variants if k % 2 == 0 else variants[::-1]):
                r = one_run(name, args + a.extra, a.seconds, k, variant, tree_root)
                runs.append(r)
                print(f"round {k + 1}/{a.rounds} {name} [{variant}]: RTF {r['rtf']:.3f}, slips {r['slips']}, "
                      f"CPU {r['cpu']} = {r['cpu_total']} %, exit {r['exit']}, load {r['loadavg'][0]:.2f}",
                      flush=True)
                for ln in r["tail"]:
                    print("   ", ln)
    rows = summarize(runs)
    print(table(rows))
    if not a.no_write:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(json.dumps({"when": time.strftime("%Y-%m-%d %H:%M:%S"), "seconds": a.seconds,
                                     "rounds": a.rounds, "extra": a.extra, "summary": rows, "runs": runs},
                                    indent=1) + "\n")
        print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
