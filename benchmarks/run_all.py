"""Run every committed benchmark in turn (``make bench``); each prints its table and writes
benchmarks/results/<name>.json. Run inside scripts/netns-run (the node benchmark starts rclpy)."""
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
BENCHES = [["bench_core.py"], ["bench_node.py", "--seconds", "10", "--rounds", "5"], ["bench_tables.py"], ["bench_trees.py"]]


def main() -> int:
    rc = 0
    for bench in BENCHES:
        print(f"\n=== {' '.join(bench)} ===", flush=True)
        rc |= subprocess.call([sys.executable, str(HERE / bench[0]), *bench[1:]])
    return rc


if __name__ == "__main__":
    sys.exit(main())
