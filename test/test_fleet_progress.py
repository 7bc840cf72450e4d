"""Issue 11's progress bar: ``ledyn_tables`` draws one bar over all tasks on a terminal (stderr a
tty), in one process and with ``--workers 2``, rising towards the bytes the tasks own; ``--no-progress``
draws none; and the tables on stdout are the same with and without it."""
from __future__ import annotations

import fcntl
import os
import pty
import re
import struct
import subprocess
import sys
import termios
import threading
from pathlib import Path

import pytest

from ledyn_ros.analysis import cli, fleet
from ledyn_ros.bags.locations import expand_bags

ROOT = Path(__file__).resolve().parents[1]
TASK_BYTES = 2_000_000        # the bag below makes several tasks


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    """A node bag above cli.PROGRESS_MIN_BYTES (smaller ones get no bar), by bench_fleet's generator."""
    out = tmp_path_factory.mktemp("progress")
    run = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "bench_fleet.py"), "--make-bag", str(out),
                          "--minutes", "0.4"], capture_output=True, text=True, timeout=900, cwd=ROOT)
    assert run.returncode == 0, run.stderr
    bag = Path(run.stdout.strip().splitlines()[-1])
    assert bag.exists() and sum(f.stat().st_size for f in bag.rglob("*") if f.is_file()) > cli.PROGRESS_MIN_BYTES
    return bag


def on_a_terminal(args) -> tuple[int, str, str]:
    """(exit status, stdout, what reached the terminal) of ``ledyn_tables ARGS`` with stderr on a pty."""
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 120, 0, 0))   # a terminal's size (tqdm
    # draws nothing in 0 columns, what a fresh pty reports)
    proc = subprocess.Popen([sys.executable, "-m", "ledyn_ros.analysis.cli", *args], cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL)
    os.close(slave)
    chunks: list[bytes] = []

    def drain():                         # the pty's buffer is small: read while the process writes
        while True:
            try:
                data = os.read(master, 65536)
            except OSError:              # EIO: every writer has closed its end
                return
            if not data:
                return
            chunks.append(data)
    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    out, _ = proc.communicate(timeout=900)
    reader.join(timeout=60)
    os.close(master)
    return proc.returncode, out.decode(), b"".join(chunks).decode(errors="replace")


@pytest.mark.parametrize("how", [[], ["--workers", "2"]], ids=["one process", "workers 2"])
def test_one_bar_over_all_tasks_on_a_terminal_and_none_with_no_progress(bag, how):
    refs = expand_bags([str(bag)], {})
    tasks = fleet.plan(refs, target_bytes=TASK_BYTES)
    assert len(tasks) >= 3, "the bag should make several tasks"
    owned = sum(t.owned_bytes for t in tasks)
    base = [str(bag), "--task-bytes", str(TASK_BYTES), "--format", "csv", *how]
    rc, out, tty = on_a_terminal(base)
    assert rc == 0, tty
    bars = re.findall(r"bags:\s+(\d+)%", tty)
    assert bars, f"no progress bar on the terminal:\n{tty[-2000:]}"
    pcts = [int(x) for x in bars]          # tqdm redraws at most every 0.1 s: the last draw may be < 100 %
    assert pcts == sorted(pcts) and len(set(pcts)) >= 2 and pcts[-1] >= 50, f"the bar went {pcts}"
    assert len(set(re.findall(r"bags:.*?/([\d.]+[kMG]?)", tty))) == 1, "more than one bar (or total) drawn"
    total = re.findall(r"bags:.*?/([\d.]+)([kMG])", tty)[-1]
    scale = {"k": 1e3, "M": 1e6, "G": 1e9}[total[1]]
    assert abs(float(total[0]) * scale - owned) <= 0.06 * owned, (total, owned)

    rc2, out2, tty2 = on_a_terminal(base + ["--no-progress"])
    assert rc2 == 0, tty2
    assert "bags:" not in tty2 and not re.search(r"\d+%\|", tty2), f"a bar despite --no-progress:\n{tty2[-2000:]}"
    assert out2 == out and out.strip(), "the tables differ with and without the bar"
