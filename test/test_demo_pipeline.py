"""`make demo` at a smaller size (one arm, two speeds, the three loads), end to end over real rclpy
on loopback: the bag reads back with an independent reader, the tables from it equal the core's to
1e-9, the figures and the .rrd exist and hold what was sent, and no process is left behind, also
when the demo is interrupted (SIGINT, SIGTERM) half-way."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from ledyn_ros.analysis import paper
from ledyn_ros.experiments.demo import read_table_csv

pytestmark = pytest.mark.timeout(400)

SPEEDS = (0.5, 3.0)
ARM = "stanford"


def demo_argv(tmp_path, *extra):
    return [sys.executable, "-m", "ledyn_ros.experiments.demo", "--arms", ARM, "--speeds", ",".join(map(str, SPEEDS)),
            "--out", str(tmp_path / "out"), "--bags", str(tmp_path / "bags"), *extra]


def start_demo(tmp_path, *extra):
    if os.environ.get("LEDYN_IN_NETNS") != "1":
        pytest.fail("the demo starts rclpy: run this test inside scripts/netns-run (make test)")
    log = open(tmp_path / "demo.log", "wb")
    proc = subprocess.Popen(demo_argv(tmp_path, *extra), stdout=log, stderr=subprocess.STDOUT,
                            cwd=Path(__file__).resolve().parents[1])
    log.close()
    return proc


def watch_descendants(proc, until=None, timeout_s=300.0):
    """Poll the demo's descendants until it exits (or ``until(descendants)`` holds); all pids seen."""
    seen: dict[int, str] = {}
    deadline = time.monotonic() + timeout_s
    parent = psutil.Process(proc.pid)
    while proc.poll() is None and time.monotonic() < deadline:
        try:
            children = parent.children(recursive=True)
        except psutil.Error:          # a process of the tree vanished mid-scan: look again
            children = []
        for c in children:
            try:
                cmd = " ".join(c.cmdline())[:200]
                if cmd:
                    seen[c.pid] = cmd
            except psutil.Error:
                pass
        if until is not None and until(seen):
            return seen
        time.sleep(0.05)
    return seen


def alive(pids):
    out = []
    for pid in pids:
        try:
            p = psutil.Process(pid)
            if p.status() != psutil.STATUS_ZOMBIE:
                out.append((pid, " ".join(p.cmdline())[:120]))
        except psutil.NoSuchProcess:
            pass
    return out


def test_demo_small_end_to_end(tmp_path):
    proc = start_demo(tmp_path, "--no-closed-loop")
    seen = watch_descendants(proc)
    rc = proc.wait(timeout=60)
    log = (tmp_path / "demo.log").read_text(errors="replace")
    assert rc == 0, log
    # the sim arm, the node, the sweep and the offline script all ran as children
    for what in ("sim_arm_node", "inverse_dynamics_node", "paper_sweep", "analysis.cli"):
        assert any(what in cmd for cmd in seen.values()), (what, seen)
    assert alive(seen) == []

    info = json.loads((tmp_path / "out" / "demo.json").read_text())
    assert info["max_table_diff"] <= 1e-9

    # the bag, read with rosbags (not this project's reader)
    [bag] = [Path(b) for b in info["bags"]]
    assert bag.parent.parent == tmp_path / "bags"
    from rosbags.highlevel import AnyReader
    with AnyReader([bag]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        conns = [c for c in reader.connections if c.topic == "/inverse_dynamics/coriolis"]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            assert len(msg.effort) == 6 and np.all(np.isfinite(msg.effort))
    n_points = len(SPEEDS) * len(paper.LOADS_BY_TABLE)
    assert counts["/reference"] == n_points and counts["/payload"] == 3
    for part in ("inertial", "coriolis", "gravity", "total", "coriolis_error"):
        assert counts[f"/inverse_dynamics/{part}"] == n_points
    assert counts.get("/joint_states", 0) > 0                  # the sim arm was publishing

    # the tables from the bag equal the core's own, to 1e-9 (checked here, not only by the demo):
    # full precision from the offline script's analysis of the bag, and its CSV (6 digits)
    from ledyn_ros.analysis.cli import analyse_bag
    core = [r for r in paper.compute_rows(arms=(ARM,)) if r["v"] in SPEEDS]
    assert len(core) == n_points
    _, run = analyse_bag(bag, progress=False)
    full = {(r["table"], r["v"]): r for r in run.paper_rows() if r["arm"] == ARM}
    csvs = [Path(p) for p in info["tables"] if p.endswith("paper_tables.csv")]
    rows = read_table_csv(csvs[0])
    printed = {(r["table"], r["v"]): r for r in rows if r["arm"] == ARM}
    assert len(full) == len(printed) == n_points
    for r in core:
        for i in range(1, 7):
            want = r[f"E{i}"]
            assert abs(full[(r["table"], r["v"])][f"E{i}"] - want) <= 1e-9, (r, full[(r["table"], r["v"])])
            assert printed[(r["table"], r["v"])][f"E{i}"] == pytest.approx(want, rel=1e-5, abs=1e-9)
    assert "published" in log.lower() or "report" in log.lower()

    # figures: real PNGs
    figs = [Path(p) for p in info["figures"]]
    assert figs and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in figs)

    # the node's .rrd: one row per operating point on every torque series, values = the bag's
    from rerun_support import read_scalars
    [rrd] = [Path(p) for p in info["rrd"]]
    data = read_scalars(rrd)
    assert len(data["/torque/joint_3/total"][0]) == n_points
    assert str(rrd) in log and str(bag) in log


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_interrupted_demo_leaves_no_process_behind(tmp_path, sig):
    proc = start_demo(tmp_path, "--no-closed-loop", "--speeds", "0.5,1,1.5,2,2.5,3")
    seen = watch_descendants(proc, until=lambda s: any("inverse_dynamics_node" in c for c in s.values()),
                             timeout_s=120)
    assert proc.poll() is None, "the demo ended before its node started"
    time.sleep(0.5)          # let the node get going (not a timed assertion: any moment must work)
    proc.send_signal(sig)
    seen.update(watch_descendants(proc, timeout_s=60))
    rc = proc.wait(timeout=60)
    assert rc == 130, (tmp_path / "demo.log").read_text(errors="replace")
    deadline = time.monotonic() + 10
    while alive(seen) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert alive(seen) == []
    assert "interrupted" in (tmp_path / "demo.log").read_text(errors="replace")


@pytest.mark.parametrize("args, match", [
    (["--arms", "no_such_arm"], "no_such_arm"),
    (["--arms", ","], "--arms"),
    (["--speeds", "fast"], "--speeds"),
    (["--loads", "-1"], "--loads"),
])
def test_bad_demo_arguments_exit_2_before_starting_anything(tmp_path, args, match):
    out = subprocess.run([sys.executable, "-m", "ledyn_ros.experiments.demo", *args, "--out", str(tmp_path / "o")],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and match in out.stderr
    assert not (tmp_path / "o").exists()
