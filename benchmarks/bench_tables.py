#!/usr/bin/env python3
"""Offline analysis speed: ``ledyn_tables`` on a synthetic 1 kHz bag of the node, against a bare
loop over the ``mcap`` reader on the same bag, in the same run.

    scripts/netns-run .venv/bin/python benchmarks/bench_tables.py [--minutes 60] [--bag-dir DIR]

The bag is generated in a temporary folder of its own (removed afterwards), or in ``--bag-dir``,
where a bag this benchmark generated before is reused. It is what the node records at 1 kHz: per sample a ``joint_states``
input, five JointState outputs (inertial, coriolis, gravity, total, coriolis_error) and the effort
command -- 7 messages per sample, 25.2 M messages per hour -- plus a payload change every 10
minutes (0, 1, 2 kg), moving the PUMA 560 along sinusoids whose speed sweeps 0-3 rad/s.
Each measurement runs in its own process so its peak RSS is its own:
  raw      mcap reader, ``iter_messages()``, no decoding           (the file read alone)
  decode   mcap reader + mcap_ros2 decoder, ``iter_decoded_messages()`` doing nothing else
           (the baseline the issue asks for: read and decode alone)
  analysis ``ledyn_ros.analysis.cli.analyse_bag``: stream, decode, join, error, bins, paper points
Target: analysis <= 2x the decode baseline, peak memory < 500 MB.
"""
from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

RATE_HZ = 1000
BLOCK = 20_000


def generate(bag_dir: Path, minutes: float) -> Path:
    import numpy as np

    from ledyn_ros.bags.stamps import NS_PER_S
    from ledyn_ros.dynamics import load_model, split_torques
    from ledyn_ros.ros.recording import BagRecorder
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))   # test support, not the package's
    from synthetic_run import record_split_run

    model = load_model("puma560")
    rec = BagRecorder(str(bag_dir), prefix=f"bench_{minutes:g}min", chunk_size=1024 * 1024)
    if rec.error:
        raise SystemExit(rec.error)
    rec.add_metadata("ledyn_ros", {"model": "puma560", "payload_model": "paper",
                                   "state_source": "joint_states", "joint_names": ",".join(model.joint_names)})
    n_total = int(minutes * 60 * RATE_HZ)
    phase = np.linspace(0, 2 * np.pi, model.n, endpoint=False)
    models = {}
    t_start = time.perf_counter()
    for start in range(0, n_total, BLOCK):
        k = np.arange(start, min(n_total, start + BLOCK))
        t = k / RATE_HZ
        amp = 3.0 * (0.5 - 0.5 * np.cos(2 * np.pi * t / 300.0))[:, None]      # speed sweep, 5 min
        w = 2.0
        q = 0.4 + (amp / w) * np.sin(w * t[:, None] + phase)
        qd = amp * np.cos(w * t[:, None] + phase)
        qdd = -amp * w * np.sin(w * t[:, None] + phase)
        loads = np.floor(t / 600.0) % 3                                        # 0/1/2 kg, 10 min each
        parts = {}
        for load in np.unique(loads):
            m = models.get(load) or models.setdefault(load, model.with_payload(float(load), payload_model="paper")
                                                      if load else model)
            sel = loads == load
            parts[load] = (sel, split_torques(m, q[sel], qd[sel], qdd[sel]))
        if len(parts) == 1:
            split = next(iter(parts.values()))[1]
        else:
            arrs = {name: np.empty_like(q) for name in ("inertial", "coriolis", "gravity", "total")}
            for sel, s in parts.values():
                for name in arrs:
                    arrs[name][sel] = getattr(s, name)
            split = type(s)(**arrs)
        stamps = 1000 * NS_PER_S + k * (NS_PER_S // RATE_HZ)
        record_split_run(rec, model.joint_names, stamps, q, qd, qdd, split, loads=loads,
                         state_source="joint_states", log_delay_ns=50_000)
        if rec.error:
            raise SystemExit(rec.error)
        done = k[-1] + 1
        el = time.perf_counter() - t_start
        print(f"\rgenerating: {done / n_total * 100:5.1f} %  {el:6.0f} s", end="", file=sys.stderr, flush=True)
    print(file=sys.stderr)
    if not rec.close():
        raise SystemExit(rec.error)
    return rec.path


def child(mode: str, bag: str) -> None:
    t0 = time.perf_counter()
    n = 0
    extra = {}
    if mode in ("raw", "decode"):
        from mcap.reader import make_reader
        from ledyn_ros.bags.reader import resolve_mcap
        with open(resolve_mcap(bag), "rb") as f:
            if mode == "raw":
                for _ in make_reader(f).iter_messages():
                    n += 1
            else:
                from mcap_ros2.decoder import DecoderFactory
                for _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                    n += 1
    else:
        from ledyn_ros.analysis import cli
        stream, run = cli.analyse_bag(bag, progress=False)
        n = stream.report.messages
        extra = {"samples": run.samples, "bins": len(run.binned.bins) if run.binned else 0,
                 "complete": stream.report.complete}
    dt = time.perf_counter() - t0
    rss_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps({"mode": mode, "seconds": dt, "messages": n, "peak_rss_mb": rss_mb, **extra}))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=60.0, help="length of the synthetic bag (default 60)")
    ap.add_argument("--bag-dir", help="keep the bag here and reuse it next time (default: a temporary "
                    "folder of this run's own)")
    ap.add_argument("--child", nargs=2, metavar=("MODE", "BAG"), help=argparse.SUPPRESS)
    ap.add_argument("--modes", default="raw,decode,analysis")
    a = ap.parse_args()
    if a.child:
        child(*a.child)
        return 0
    if a.bag_dir is None:
        with tempfile.TemporaryDirectory(prefix="ledyn_bench_") as tmp:
            return run(a, Path(tmp))
    return run(a, Path(a.bag_dir))


def run(a, bag_dir: Path) -> int:
    existing = sorted(p for p in bag_dir.glob(f"bench_{a.minutes:g}min_*") if (p / "metadata.yaml").is_file())
    if existing:
        bag = existing[-1]
        print(f"bag: {bag} (reused)")
    else:
        t0 = time.perf_counter()
        bag = generate(bag_dir, a.minutes)
        print(f"bag: {bag} (generated in {time.perf_counter() - t0:.0f} s)")
    size = sum(f.stat().st_size for f in bag.glob("*.mcap"))
    print(f"size {size / 1e6:.0f} MB, {a.minutes:g} min at {RATE_HZ} Hz, 7 messages per sample")
    res = {}
    for mode in a.modes.split(","):
        p = subprocess.run([sys.executable, __file__, "--child", mode, str(bag)], capture_output=True, text=True)
        if p.returncode != 0:
            print(p.stderr, file=sys.stderr)
            return 1
        res[mode] = json.loads(p.stdout.strip().splitlines()[-1])
        r = res[mode]
        print(f"{mode:9s} {r['messages']:>10d} msgs  {r['seconds']:8.1f} s  "
              f"{r['messages'] / r['seconds']:>9.0f} msg/s  {r['seconds'] / r['messages'] * 1e6:6.2f} us/msg  "
              f"peak RSS {r['peak_rss_mb']:6.0f} MB", flush=True)
    if "analysis" in res and "decode" in res:
        ratio = res["analysis"]["seconds"] / res["decode"]["seconds"]
        print(f"analysis / decode baseline: {ratio:.2f}x (target <= 2x); "
              f"analysis peak RSS {res['analysis']['peak_rss_mb']:.0f} MB (target < 500 MB)")
        if "raw" in res:
            print(f"analysis / raw read (no decoding): {res['analysis']['seconds'] / res['raw']['seconds']:.2f}x")
        out = Path(__file__).resolve().parent / "results" / (
            "tables.json" if a.minutes == 60 else f"tables_{a.minutes:g}min.json")
        # this invocation's figures only: ratios hold between measurements of one run
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(json.dumps({"bag": str(bag), "minutes": a.minutes, "rate_hz": RATE_HZ,
                                   "messages_per_sample": 7, "size_mb": size / 1e6,
                                   "ratio_analysis_to_decode": ratio, "runs": res}, indent=2) + "\n")
        print(f"results: {out}")
        if a.minutes < 60:
            f = 60.0 / a.minutes
            print(f"extrapolated to one hour (linear, x{f:g}): analysis {res['analysis']['seconds'] * f:.0f} s, "
                  f"decode baseline {res['decode']['seconds'] * f:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
