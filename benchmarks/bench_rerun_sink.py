"""Benchmark: what the Rerun sink writes for a node at 1 kHz, with and without decimation.

    .venv/bin/python benchmarks/bench_rerun_sink.py [--seconds 10] [--rates 0 100]

Logs --seconds of PUMA 560 samples at 1 kHz of stamp time (random states, the core's split and
§4.2 error, the state and the pose) through ``RerunSink.log_sample`` into ``save:`` files, once per
``rerun_max_rate`` in --rates (0: every sample), and reports the file size, per hour of such a run.
No ROS. Writes benchmarks/results/rerun_sink.json (--no-write: not).
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
RESULTS = ROOT / "benchmarks" / "results" / "rerun_sink.json"


def main(argv=None) -> int:
    from ledyn_ros.dynamics import load_model, split_torques
    from ledyn_ros.dynamics.metric import coriolis_error_pct
    from ledyn_ros.viz.rerun_sink import RerunSink

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--rates", type=float, nargs="+", default=[0.0, 100.0])
    ap.add_argument("--no-write", action="store_true")
    a = ap.parse_args(argv)
    model = load_model("puma560")
    n = int(a.seconds * 1000)
    rng = np.random.default_rng(1)
    q, qd = rng.uniform(-1, 1, (n, 6)), rng.uniform(-1, 1, (n, 6))
    s = split_torques(model, q, qd, np.zeros((n, 6)))
    err = coriolis_error_pct(s)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for rate in a.rates:
            path = Path(tmp) / f"rate_{rate:g}.rrd"
            sink = RerunSink(f"save:{path}", model.joint_names, model=model, max_rate_hz=rate)
            for i in range(n):
                sink.log_sample(1_765_000_000_000_000_000 + i * 1_000_000, list(s.inertial[i]), list(s.coriolis[i]),
                                list(s.gravity[i]), list(s.total[i]), list(err[i]), list(q[i]), list(qd[i]))
            sink.close()
            size = path.stat().st_size
            rows.append({"max_rate_hz": rate, "seconds": a.seconds, "bytes": size,
                         "gb_per_hour": size * 3600 / a.seconds / 1e9, "decimated": sink.counts["decimated"]})
            print(f"rerun_max_rate {rate:g}: {size / 1e6:.1f} MB for {a.seconds:g} s at 1 kHz, "
                  f"{rows[-1]['gb_per_hour']:.2f} GB per hour")
    if not a.no_write:
        RESULTS.write_text(json.dumps({"command": "python benchmarks/bench_rerun_sink.py "
                                       + " ".join(sys.argv[1:] if argv is None else argv),
                                       "date_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                                       "rows": rows}, indent=2) + "\n")
        print(f"wrote {RESULTS.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
