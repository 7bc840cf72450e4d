"""The payload in the live loop (issue 25, items 3-4): ``ledyn_live`` with the sim carrying a payload
the node is not told about and ``--estimate-payload``, against the same loop told the payload.

    scripts/netns-run .venv-test/bin/python benchmarks/bench_live_payload.py --rounds 3 \\
        --out benchmarks/results/live_payload.json --figure doc/images/live_payload.png

Per round, alternately: ``told`` (``--payload KG --payload-com X,Y,Z``: the node is told it, the sim
carries it from the start) and ``estimated`` (``--sim-payload KG --sim-payload-com X,Y,Z
--sim-payload-at T_PICK --estimate-payload``). Both sims derive their gains with the payload on, so
the gains are the same. The told run carries the estimator's load too: this script starts a
``payload_estimator`` beside it on the same joint_states and clock, its ``payload`` remapped to
``payload_unheard`` so that the node never hears it (``--told-without-estimator``: not). The
measure is the tracking error RMS of the sim's joints over the status periods of ledyn_live after
the convergence window (``--settle`` s of sim time after T_PICK, the told run over the same sim
times), pooled by sample count; the ratio is estimated / told, per round, and its median. Per joint
too: this script reads the sim's ``/diagnostics`` itself (``tracking_error_rms_per_joint_rad``), with
the sim's real-time factor and slips, and every message on ``payload`` (what the node was offered:
mass, COM, inertia). ``--figure``: one more run, with a pick-up and a put-down (``--sim-payload-at
T_PICK,T_DROP``), plotted from ledyn_live's status lines (one every 2 s): what the sim carries, what
the node carries, the estimator's estimate, and the tracking error, against sim time.

No timing is taken here: the machine is shared, so the script prints the load average before and
after each run.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import re
import statistics
import subprocess
import signal
import sys
import threading
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINE = re.compile(r"^ledyn_live:\s+[\d.]+ s \| .*?sim time (?P<sim>[\d.]+) s in .*?"
                  r"tracking error RMS (?P<rms>[\d.e+-]+|nan), max (?P<max>[\d.e+-]+) rad"
                  r"(?: \| payload: sim (?P<simkg>[\d.]+) kg, node (?P<nodekg>[\d.e+-]+|\?) kg from (?P<src>[^,\s]+)"
                  r"(?:, estimator (?P<state>\w+) (?P<est>[\d.e+-]+|\?) ± (?P<sig>[\d.e+-]+|\?) kg)?.*)?$")


def load_average() -> str:
    return " ".join(Path("/proc/loadavg").read_text().split()[:3])


class Listener:
    """This script's own rclpy node: the sim's diagnostics (per-joint tracking error, real-time
    factor, slips) and every message on ``payload``, while one run lasts."""

    def __init__(self):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import InertiaStamped
        from rclpy.executors import SingleThreadedExecutor

        from ledyn_ros.ros import qos
        self.rclpy = rclpy
        rclpy.init()
        self.node = rclpy.create_node("bench_live_payload")
        self.sim, self.payloads, self.estimator = [], [], {}
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, qos.DIAGNOSTICS)
        self.node.create_subscription(InertiaStamped, "payload", self._on_payload, qos.PAYLOAD)
        self.executor = SingleThreadedExecutor()
        self.executor.add_node(self.node)
        self._stop = False
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self):
        while not self._stop:
            self.executor.spin_once(timeout_sec=0.1)

    def _on_diag(self, msg):
        for st in msg.status:
            v = {kv.key: kv.value for kv in st.values}
            if st.name.startswith("/sim_arm:") and "tracking_error_rms_per_joint_rad" in v:
                try:
                    per = [float(x) for x in v["tracking_error_rms_per_joint_rad"].split()]
                    row = {"sim_s": float(v["sim_time_s"]), "per_joint": per,
                           "states": int(v["tracking_error_samples"]) // max(len(per), 1),
                           "rtf": float(v["real_time_factor"]), "slips": int(v["slips"])}
                except (KeyError, ValueError):
                    continue
                self.sim.append(row)
            elif ": payload estimator" in st.name and st.name.startswith("/payload_estimator"):
                self.estimator = v

    def _on_payload(self, msg):
        i = msg.inertia
        self.payloads.append({"mass": i.m, "com": [i.com.x, i.com.y, i.com.z],
                              "inertia": [i.ixx, i.iyy, i.izz, i.ixy, i.ixz, i.iyz],
                              "stamp_s": msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec})

    def close(self) -> dict:
        self._stop = True
        self._thread.join(timeout=5)
        out = {"sim": self.sim, "payloads": self.payloads, "estimator": self.estimator}
        self.node.destroy_node()
        self.rclpy.try_shutdown()
        return out


def per_joint_rms(sim_rows, t_from: float) -> list[float]:
    """Each joint's RMS over the sim's periods from sim time ``t_from`` on, pooled by state count."""
    rows = [r for r in sim_rows if r["sim_s"] >= t_from and r["states"] > 0 and all(map(math.isfinite, r["per_joint"]))]
    if not rows:
        return []
    n = sum(r["states"] for r in rows)
    return [math.sqrt(sum(r["states"] * r["per_joint"][j] ** 2 for r in rows) / n) for j in range(len(rows[0]["per_joint"]))]


def shadow_estimator(out_dir: Path, model: str):
    """A payload_estimator on the loop's joint_states and clock whose payload nobody hears."""
    out_dir.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "ledyn_ros.ros.payload_estimator_node", "--ros-args", "-p", f"model:={model}",
           "-p", "use_sim_time:=true", "-r", "payload:=payload_unheard", "-r", "__node:=payload_estimator_unheard"]
    log = open(out_dir / "payload_estimator_unheard.log", "w")
    return subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT), log


def run_live(args, duration: float, out_dir: Path, shadow: str | None = None) -> list[dict]:
    """ledyn_live for ``duration`` s with ``args``; its status lines parsed (sim time, RMS, payloads);
    ``shadow``: a model name, to run an unheard payload_estimator beside it. Returns (rows, what the
    Listener saw)."""
    cmd = [sys.executable, "-m", "ledyn_ros.experiments.live", "--duration", str(duration),
           "--out", str(out_dir), *args]
    extra = shadow_estimator(out_dir, shadow) if shadow else None
    listener = Listener()
    try:
        proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=duration + 180,
                              env=dict(os.environ, PYTHONUNBUFFERED="1"))
    finally:
        seen = listener.close()
        if extra is not None:
            extra[0].send_signal(signal.SIGINT)
            try:
                extra[0].wait(timeout=20)
            except subprocess.TimeoutExpired:
                extra[0].kill()
            extra[1].close()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} exited {proc.returncode}:\n{proc.stdout[-3000:]}\n{proc.stderr[-3000:]}")
    rows = []
    for line in proc.stdout.splitlines():
        m = LINE.match(line)
        if not m or m["rms"] == "nan":
            continue
        row = {"sim_s": float(m["sim"]), "rms": float(m["rms"]), "max": float(m["max"])}
        for k in ("simkg", "nodekg", "est", "sig"):
            v = m[k]
            row[k] = float(v) if v not in (None, "?") else math.nan
        row["src"], row["state"] = m["src"], m["state"]
        rows.append(row)
    if not rows:
        raise SystemExit(f"no status lines from {' '.join(cmd)}:\n{proc.stdout[-3000:]}")
    return rows, seen


def pooled_rms(rows, t_from: float) -> float:
    """RMS over the status periods from sim time ``t_from`` on (each period ~2 s of wall time; equal
    weights: the sim publishes at a steady rate)."""
    vals = [r["rms"] for r in rows if r["sim_s"] >= t_from]
    return math.sqrt(sum(v * v for v in vals) / len(vals)) if vals else math.nan


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mass", type=float, default=2.0)
    p.add_argument("--com", default="0,0,0.05")
    p.add_argument("--pick", type=float, default=5.0, help="sim time of the pick-up, s")
    p.add_argument("--settle", type=float, default=10.0, help="sim s after the pick-up left out of the RMS")
    p.add_argument("--duration", type=float, default=35.0, help="wall s of each run")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--out", default=None)
    p.add_argument("--figure", default=None)
    p.add_argument("--drop", type=float, default=25.0, help="the figure run's put-down, sim s")
    p.add_argument("--figure-duration", type=float, default=45.0)
    p.add_argument("--told-without-estimator", action="store_true",
                   help="the told run without the unheard payload_estimator beside it (the load unequal)")
    a = p.parse_args(argv)
    tmp = ROOT / "out" / "bench_live_payload"
    load0 = load_average()
    print(f"load average before: {load0}", flush=True)
    told_args = ["--payload", str(a.mass), "--payload-com", a.com]
    est_args = ["--sim-payload", str(a.mass), "--sim-payload-com", a.com, "--sim-payload-at", str(a.pick),
                "--estimate-payload"]
    t_from = a.pick + a.settle
    rounds = []
    for k in range(a.rounds):
        r = {}
        for name, args in (("told", told_args), ("estimated", est_args)) if k % 2 == 0 else \
                (("estimated", est_args), ("told", told_args)):
            load = load_average()
            shadow = "puma560" if name == "told" and not a.told_without_estimator else None
            rows, seen = run_live(args, a.duration, tmp / f"{name}_{k}", shadow=shadow)
            sim = [x for x in seen["sim"] if x["sim_s"] >= t_from]
            r[name] = {"rms_rad": pooled_rms(rows, t_from), "periods": sum(x["sim_s"] >= t_from for x in rows),
                       "per_joint_rms_rad": per_joint_rms(seen["sim"], t_from),
                       "rtf": [x["rtf"] for x in sim], "slips": sim[-1]["slips"] if sim else None,
                       "load_before": load, "load_after": load_average(), "estimator_beside": bool(shadow),
                       "payloads": seen["payloads"], "estimator": seen["estimator"], "rows": rows}
            rtf = r[name]["rtf"]
            print(f"round {k + 1} {name}: tracking RMS {r[name]['rms_rad']:.3e} rad over sim time >= {t_from:g} s "
                  f"({r[name]['periods']} status periods); per joint "
                  f"{' '.join(f'{x:.2e}' for x in r[name]['per_joint_rms_rad'])} rad; real-time factor "
                  f"{min(rtf, default=math.nan):.2f}-{max(rtf, default=math.nan):.2f}, slips {r[name]['slips']}; "
                  f"load {load} -> {r[name]['load_after']}; {len(seen['payloads'])} payload messages", flush=True)
        r["ratio"] = r["estimated"]["rms_rad"] / r["told"]["rms_rad"]
        print(f"round {k + 1}: estimated / told = {r['ratio']:.2f}", flush=True)
        rounds.append(r)
    ratios = [r["ratio"] for r in rounds]
    summary = {"mass_kg": a.mass, "com_m": a.com, "pick_s": a.pick, "from_sim_s": t_from, "duration_s": a.duration,
               "ratios": ratios, "median_ratio": statistics.median(ratios) if ratios else math.nan,
               "told_rms_rad": [r["told"]["rms_rad"] for r in rounds],
               "estimated_rms_rad": [r["estimated"]["rms_rad"] for r in rounds],
               "load_before": load0}
    fig_rows = None
    if a.figure:
        fig_rows, _ = run_live(["--sim-payload", str(a.mass), "--sim-payload-com", a.com,
                             "--sim-payload-at", f"{a.pick},{a.drop}", "--estimate-payload"],
                            a.figure_duration, tmp / "figure")
        summary["figure_rows"] = fig_rows
        plot(fig_rows, a, Path(a.figure))
        print(f"figure: {a.figure}")
    summary["load_after"] = load_average()
    summary["rounds"] = rounds
    print(f"median estimated / told: {summary['median_ratio']:.2f} (rounds {[round(x, 2) for x in ratios]}); "
          f"load average after: {summary['load_after']}")
    if a.out:
        Path(a.out).parent.mkdir(parents=True, exist_ok=True)
        Path(a.out).write_text(json.dumps(summary, indent=1))
    return 0


def plot(rows, a, path: Path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    t = [r["sim_s"] for r in rows]
    fig, (ax1, ax2) = plt.subplots(2, 1, sharex=True, figsize=(8, 5.5))
    ax1.step(t, [r["simkg"] for r in rows], where="post", label="the sim carries", color="0.5", lw=3, alpha=0.5)
    ax1.plot(t, [r["est"] for r in rows], "o-", ms=3, label="estimator's estimate")
    ax1.step(t, [r["nodekg"] for r in rows], where="post", label="the node carries (from the estimator)")
    ax1.set_ylabel("mass, kg")
    ax1.legend(fontsize=8)
    ax1.set_title(f"ledyn_live --estimate-payload, PUMA 560: {a.mass:g} kg picked up at {a.pick:g} s, "
                  f"put down at {a.drop:g} s", fontsize=9)
    ax2.semilogy(t, [r["rms"] for r in rows], "o-", ms=3, label="RMS per status period")
    ax2.semilogy(t, [r["max"] for r in rows], ".", ms=4, color="0.5", label="max")
    for x in (a.pick, a.drop):
        ax1.axvline(x, color="k", lw=0.5, ls=":")
        ax2.axvline(x, color="k", lw=0.5, ls=":")
    ax2.set_ylabel("tracking error q_ref − q, rad")
    ax2.set_xlabel("sim time, s (end of each 2 s status period)")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


if __name__ == "__main__":
    sys.exit(main())
