"""One supervisor for every child process the drivers, the tests and the benchmarks start.

Each child leads a process group of its own (``start_new_session``), its output goes to a log file
(or where the caller says), and stopping it sends SIGINT, then SIGTERM, then SIGKILL to its group,
with one grace period after each (:data:`STOP_GRACE_S`), and then reaps any descendant that left the
group (a process that started a session of its own). ``stop_all`` does that for every child at once
(the last started is signalled first) and runs at exit too, so nothing is left behind.

:func:`command` is the argv that runs an executable of :data:`ledyn_ros.executables.EXECUTABLES`
with this interpreter (so PATH does not matter).
"""
from __future__ import annotations

import atexit
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import psutil

from ..executables import EXECUTABLES

STOP_GRACE_S = (5.0, 3.0, 2.0)     # s after SIGINT, after SIGTERM, after SIGKILL
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGKILL)
LOG = "log"                        # ``start(stdout=LOG)``: into ``<log_dir>/<name>.log``


class ChildTimeout(RuntimeError):
    """A child given to :meth:`Supervisor.run` did not finish in time (it has been stopped)."""


def parsed_args(parse, argv):
    """``parse(argv)`` (an argparse parser's ``parse_args``), or, where argparse would exit, the
    driver's exit status instead: 2 for a usage error, 0 for ``--help``."""
    try:
        return parse(argv)
    except SystemExit as e:
        return 2 if e.code else 0


_deferring = 0                     # depth of interrupts_deferred() blocks
_pending: int | None = None        # a signal that arrived inside one


def _interrupt(signum, frame):
    global _pending
    if _deferring:
        _pending = signum
        return
    raise KeyboardInterrupt(f"signal {signum}")


def interrupt_on_signals(ignore: bool = False) -> None:
    """A driver's signals: SIGINT (Ctrl-C), SIGTERM and SIGHUP raise KeyboardInterrupt (unwind,
    stopping every child on the way out), except inside :func:`interrupts_deferred`, where the signal
    waits for the block's end; ``ignore``: all three ignored (during that bounded cleanup, which a
    second Ctrl-C must not cut short)."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        try:
            signal.signal(sig, signal.SIG_IGN if ignore else _interrupt)
        except (ValueError, OSError):
            pass                                 # not the main thread: the caller handles it


@contextmanager
def interrupts_deferred():
    """A signal handled by :func:`interrupt_on_signals` that arrives inside the block raises
    KeyboardInterrupt when the block ends, not where it arrived. Wrap calls into C++ that call back
    into Python: rclpy's executor converts each message it takes by calling the message class, and a
    KeyboardInterrupt raised there comes out of pybind11 as a RuntimeError ("Unable to convert call
    argument '0' to Python object") instead of an interrupt."""
    global _deferring, _pending
    _deferring += 1
    try:
        yield
    finally:
        _deferring -= 1
        if not _deferring and _pending is not None:
            signum, _pending = _pending, None
            raise KeyboardInterrupt(f"signal {signum}")


def command(name: str, *args: str) -> list[str]:
    """argv that runs the executable ``name`` (a key of EXECUTABLES) with this interpreter."""
    module, func = EXECUTABLES[name].split(":")
    code = f"import sys; from {module} import {func}; sys.exit({func}())"
    return [sys.executable, "-c", code, *args]


@dataclass
class Child:
    name: str
    proc: subprocess.Popen
    log_path: Path | None

    @property
    def pid(self) -> int:
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc.poll() is None

    def log(self) -> str:
        try:
            return self.log_path.read_text(errors="replace") if self.log_path else ""
        except OSError:
            return ""

    def tail(self, lines: int = 15) -> str:
        return "\n".join(self.log().splitlines()[-lines:])


class Supervisor:
    """Child processes, each the leader of its own process group; see the module docstring."""

    def __init__(self, log_dir=None, env=None, cwd=None):
        self.log_dir = Path(log_dir) if log_dir is not None else None
        self.env = dict(os.environ if env is None else env)
        self.cwd = cwd
        self.children: list[Child] = []
        atexit.register(self.stop_all)

    def start(self, name: str, argv: list[str], log_name: str | None = None, *, stdout=LOG,
              text: bool = False, env: dict | None = None) -> Child:
        """Start ``argv``; ``stdout``: LOG (a log file, stderr with it), or anything Popen takes
        (None: this process's own, ``subprocess.PIPE``: ``child.proc.stdout``, str if ``text``).
        ``env`` is added to the supervisor's."""
        full_env = self.env if env is None else {**self.env, **env}
        log_path = None
        if stdout == LOG:
            if self.log_dir is None:
                raise ValueError("Supervisor: a log file needs a log_dir")
            self.log_dir.mkdir(parents=True, exist_ok=True)
            log_path = self.log_dir / f"{log_name or name}.log"
            out = open(log_path, "wb")
            err = subprocess.STDOUT
        else:
            out, err = stdout, None
        try:
            proc = subprocess.Popen(argv, stdout=out, stderr=err, stdin=subprocess.DEVNULL, env=full_env,
                                    cwd=self.cwd, start_new_session=True, text=text)
        finally:
            if log_path is not None:
                out.close()
        child = Child(name, proc, log_path)
        self.children.append(child)
        return child

    def run(self, name: str, argv: list[str], timeout_s: float, log_name: str | None = None) -> Child:
        """Start, wait up to ``timeout_s``; stopped (and ChildTimeout) if it overruns."""
        child = self.start(name, argv, log_name)
        try:
            child.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.stop(child)
            raise ChildTimeout(f"{name} did not finish within {timeout_s:g} s; log {child.log_path}:\n"
                               f"{child.tail()}") from None
        return child

    @staticmethod
    def send(child: Child, sig) -> bool:
        """``sig`` to the child's process group; False when the group is gone."""
        try:
            os.killpg(child.pid, sig)       # the child leads its group (start_new_session)
            return True
        except (ProcessLookupError, PermissionError):
            return False

    def stop(self, child: Child) -> int | None:
        """SIGINT, then SIGTERM, then SIGKILL to the child's group (and to any descendant that left
        it); returns the child's exit code."""
        self._stop([child])
        return child.proc.returncode

    def stop_all(self) -> dict:
        """Every child stopped as :meth:`stop` does, all at once; exit codes by name."""
        self._stop(list(reversed(self.children)))
        return {c.name: c.proc.returncode for c in self.children}

    def close(self) -> dict:
        """stop_all, and no longer at exit."""
        codes = self.stop_all()
        atexit.unregister(self.stop_all)
        return codes

    def pids(self) -> list[int]:
        return [c.pid for c in self.children]

    # ---- stopping
    def _stop(self, children: list[Child]) -> None:
        below: dict[int, psutil.Process] = {}
        pending = [c for c in children if self._running(c)]
        for sig, grace in zip(STOP_SIGNALS, STOP_GRACE_S):
            if not pending:
                break
            for c in pending:
                below.update(self._descendants(c.pid))
                self.send(c, sig)
            deadline = time.monotonic() + grace
            while pending and time.monotonic() < deadline:
                time.sleep(0.05)
                pending = [c for c in pending if self._running(c)]
        for c in children:
            try:
                c.proc.wait(timeout=1.0)
            except subprocess.TimeoutExpired:
                pass
        self._reap(below.values())

    def _running(self, child: Child) -> bool:
        """The child, or anything left in its group (poll first: it reaps the child)."""
        return child.proc.poll() is None or self.send(child, 0)

    @staticmethod
    def _descendants(pid: int) -> dict:
        """{pid: psutil.Process} of every process below ``pid`` (which may have started sessions of
        its own, out of reach of its process group)."""
        try:
            return {p.pid: p for p in psutil.Process(pid).children(recursive=True)}
        except psutil.Error:       # gone already: its group still gets the signals
            return {}

    @staticmethod
    def _reap(procs) -> None:
        """SIGTERM, then SIGKILL, to descendants still alive once their parent is gone."""
        def running(p):
            try:
                return p.is_running() and p.status() != psutil.STATUS_ZOMBIE
            except psutil.Error:
                return False

        left = [p for p in procs if running(p)]
        for sig in (signal.SIGTERM, signal.SIGKILL):
            if not left:
                return
            for p in left:
                try:
                    p.send_signal(sig)
                except psutil.Error:
                    pass
            _, left = psutil.wait_procs(left, timeout=STOP_GRACE_S[2])
