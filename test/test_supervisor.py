"""The one table of executables and the one process supervisor: the installed console scripts are
the table, every entry names a callable, ``ros/`` does not import the drivers, and stopping reaches
every process (SIGINT first, then SIGTERM, then SIGKILL; descendants that left the group too)."""
from __future__ import annotations

import ast
import importlib
import os
import signal
import sys
import time
from importlib.metadata import distribution
from pathlib import Path

import psutil

from ledyn_ros.executables import EXECUTABLES
from ledyn_ros.experiments.supervisor import Supervisor, command, interrupt_on_signals, interrupts_deferred

ROOT = Path(__file__).resolve().parents[1]


def alive(pids):
    out = []
    for pid in pids:
        try:
            if psutil.Process(pid).status() != psutil.STATUS_ZOMBIE:
                out.append(pid)
        except psutil.NoSuchProcess:
            pass
    return out


def test_the_installed_console_scripts_are_the_table():
    scripts = {e.name: e.value for e in distribution("ledyn_ros").entry_points if e.group == "console_scripts"}
    assert scripts == EXECUTABLES


def test_every_executable_names_a_callable():
    for name, target in EXECUTABLES.items():
        module, func = target.split(":")
        assert callable(getattr(importlib.import_module(module), func)), name


def test_the_ros_layer_does_not_import_the_drivers():
    for path in sorted((ROOT / "ledyn_ros" / "ros").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                names = [("." * node.level) + (node.module or "")]
            elif isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            else:
                continue
            for n in names:
                assert "experiments" not in n, f"{path.name} imports {n}"


def test_command_runs_an_executable_and_run_returns_it(tmp_path):
    sup = Supervisor(tmp_path / "logs")
    child = sup.run("ledyn_urdf", command("ledyn_urdf", "planar2"), timeout_s=120.0)
    assert child.proc.returncode == 0, child.log()
    assert child.log().lstrip().startswith("<?xml") and "<robot" in child.log()
    bad = sup.run("ledyn_urdf", command("ledyn_urdf", "no_such_arm"), timeout_s=120.0, log_name="bad")
    assert bad.proc.returncode == 2 and "no_such_arm" in bad.log()
    sup.close()


def wait_for_log(child, ready, timeout=60.0):
    """Until ``ready(child's log)`` holds (the child has set up what the test needs), at most ``timeout`` s."""
    deadline = time.monotonic() + timeout
    while not ready(child.log()) and time.monotonic() < deadline:
        time.sleep(0.05)


def test_sigint_first_a_child_that_handles_it_exits_by_itself(tmp_path):
    sup = Supervisor(tmp_path / "logs")
    code = ("import signal, sys, time\n"
            "def bye(*_):\n    print('got', signal.Signals(_[0]).name, flush=True); sys.exit(0)\n"
            "signal.signal(signal.SIGINT, bye); signal.signal(signal.SIGTERM, bye)\n"
            "print('ready', flush=True); time.sleep(300)\n")
    child = sup.start("polite", [sys.executable, "-c", code])
    wait_for_log(child, lambda log: "ready" in log)
    assert sup.stop(child) == 0                      # its own exit: SIGKILL would give -9
    assert "got SIGINT" in child.log() and "SIGTERM" not in child.log()   # never escalated
    sup.close()


def test_stop_reaches_a_grandchild_that_left_the_process_group(tmp_path):
    """A child that starts its own session below it (as closed_loop does) and ignores SIGINT and
    SIGTERM: it gets SIGKILL, and the grandchild is still found and stopped."""
    sup = Supervisor(tmp_path / "logs")
    code = ("import subprocess, sys, time, signal\n"
            "signal.signal(signal.SIGINT, signal.SIG_IGN); signal.signal(signal.SIGTERM, signal.SIG_IGN)\n"
            "p = subprocess.Popen([sys.executable, '-c', 'import time; time.sleep(300)'], start_new_session=True)\n"
            "print(p.pid, flush=True); time.sleep(300)\n")
    child = sup.start("stubborn", [sys.executable, "-c", code])
    wait_for_log(child, lambda log: log.strip())
    grandchild = int(child.log().split()[0])
    assert psutil.pid_exists(grandchild)
    codes = sup.stop_all()
    assert codes == {"stubborn": -signal.SIGKILL}         # SIGINT and SIGTERM were ignored
    assert alive([grandchild]) == []
    sup.close()


def test_a_signal_inside_interrupts_deferred_waits_for_the_block_end():
    """ledyn_live's monitor once died with pybind11's RuntimeError when Ctrl-C landed while rclpy
    converted a message; inside interrupts_deferred the signal is raised after the block instead."""
    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)}
    try:
        interrupt_on_signals()
        reached = []
        try:
            with interrupts_deferred():
                os.kill(os.getpid(), signal.SIGINT)
                for _ in range(1000):          # the handler runs between bytecodes: give it many
                    reached.append(1)
            raise AssertionError("no KeyboardInterrupt at the end of the block")
        except KeyboardInterrupt as exc:
            assert len(reached) == 1000, "the interrupt cut the block short"
            assert str(signal.SIGINT.value) in str(exc)
        try:                                   # outside a block: at once, as before
            os.kill(os.getpid(), signal.SIGTERM)
            for _ in range(1000):
                pass
            raise AssertionError("SIGTERM did not interrupt")
        except KeyboardInterrupt:
            pass
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)
