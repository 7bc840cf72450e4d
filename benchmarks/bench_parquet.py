#!/usr/bin/env python3
"""What ``--parquet`` costs: the analysis of a bag of the node with and without writing the
per-sample table, in alternating rounds in this one process, as ratios of medians.

    scripts/netns-run .venv/bin/python benchmarks/bench_parquet.py [--minutes 1] [--rounds 5] [--bag-dir DIR]

The bag is ``bench_tables.generate``'s (what the node records at 1 kHz, PUMA 560, 7 messages per
sample), in a temporary folder removed afterwards, or in ``--bag-dir`` (reused there). Each round
runs ``cli.analyse_bag`` on it twice, once plain and once with a ``parquet.PartWriter`` as the
``rows=`` hook (the order alternating between rounds); CPU time (process_time: all threads,
pyarrow's included) and wall time are taken per run, and the CPU time spent inside the writer
(its calls and its close: a figure that load on the machine disturbs much less than the ratio of
two runs). Printed: the medians, their ratios, the writer's share, and the Parquet's size (bytes
per row, per sample, against the bag's bytes).
"""
from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


class Timed:
    """A PartWriter whose calls (and close) are timed: the writer's own CPU time inside the run."""

    def __init__(self, writer):
        self.writer, self.cpu = writer, 0.0

    def __call__(self, *args, **kw):
        c = time.process_time()
        self.writer(*args, **kw)
        self.cpu += time.process_time() - c

    def close(self):
        c = time.process_time()
        self.writer.close()
        self.cpu += time.process_time() - c


def one(bag: Path, out: Path | None) -> tuple[float, float, int, float]:
    """(CPU s, wall s, samples, CPU s inside the writer) of one analysis of ``bag``."""
    from ledyn_ros.analysis import cli, parquet
    part = Timed(parquet.PartWriter(out, bag.name)) if out is not None else None
    c0, w0 = time.process_time(), time.perf_counter()
    _, run = cli.analyse_bag(bag, progress=False, rows=part)
    if part is not None:
        part.close()
    return time.process_time() - c0, time.perf_counter() - w0, run.samples, part.cpu if part else 0.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=1.0, help="length of the 1 kHz bag (default 1)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--bag-dir", help="keep the bag here (and reuse one generated before)")
    a = ap.parse_args()
    from bench_tables import generate
    tmp = Path(tempfile.mkdtemp(prefix="bench_parquet_"))
    try:
        bag_dir = Path(a.bag_dir) if a.bag_dir else tmp / "bags"
        bag_dir.mkdir(parents=True, exist_ok=True)
        found = sorted(bag_dir.glob(f"bench_{a.minutes:g}min_*"))
        bag = found[-1] if found else generate(bag_dir, a.minutes)
        bag_bytes = sum(f.stat().st_size for f in Path(bag).rglob("*") if f.is_file())
        plain, table = [], []
        size = rows = samples = 0
        for r in range(a.rounds):
            order = ("plain", "parquet") if r % 2 == 0 else ("parquet", "plain")
            for what in order:
                out = tmp / f"pq_{r}" if what == "parquet" else None
                cpu, wall, samples, inside = one(Path(bag), out)
                (table if out is not None else plain).append((cpu, wall, inside))
                if out is not None:
                    files = list(out.rglob("*.parquet"))
                    import pyarrow.parquet as pq
                    rows = sum(pq.ParquetFile(f).metadata.num_rows for f in files)
                    size = sum(f.stat().st_size for f in files)
                    shutil.rmtree(out)
        med = [tuple(statistics.median(x[k] for x in runs) for k in (0, 1, 2)) for runs in (plain, table)]
        share = statistics.median(x[2] / x[0] for x in table)
        print(f"bag: {a.minutes:g} min at 1 kHz, {samples} samples, {bag_bytes / 1e6:.1f} MB; {a.rounds} rounds, "
              f"alternating, medians")
        print("| run | CPU s | wall s |")
        print("|---|---|---|")
        print(f"| analysis | {med[0][0]:.2f} | {med[0][1]:.2f} |")
        print(f"| analysis + --parquet | {med[1][0]:.2f} | {med[1][1]:.2f} |")
        print(f"| ratio | {med[1][0] / med[0][0]:.2f}x | {med[1][1] / med[0][1]:.2f}x |")
        print(f"the writer's own CPU time: {med[1][2]:.2f} s, {100 * share:.1f} % of the run with --parquet "
              f"({1e6 * med[1][2] / samples:.1f} µs per sample)")
        print(f"parquet: {rows} rows, {size / 1e6:.2f} MB: {size / rows:.1f} B/row, {size / samples:.0f} B/sample, "
              f"{100 * size / bag_bytes:.0f} % of the bag")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
