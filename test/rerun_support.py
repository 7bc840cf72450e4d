"""Real Rerun viewer processes for the tests: the rerun executable of the rerun-sdk wheel, run as
``rerun --save FILE --port P`` (it receives over gRPC as a viewer does and writes what it got; no
window needed), and waiting for what it wrote."""
from __future__ import annotations

import signal
import subprocess
import time

from ledyn_ros.viz import rerun_sink
from ledyn_ros.viz.rerun_sink import read_scalars


def real_viewer():
    exe = rerun_sink.viewer_executable()
    assert exe, "rerun-sdk ships its viewer binary (rerun_cli/rerun)"
    return exe


def wait_listening(port, timeout_s=60.0):
    deadline = time.monotonic() + timeout_s
    while rerun_sink._listening(f"rerun+http://127.0.0.1:{port}/proxy", 0.2) is not None:
        assert time.monotonic() < deadline, f"nothing listens on {port}"
        time.sleep(0.1)


def wait_rows(path, entity, n, timeout_s=60.0):
    """Until ``path`` (written by a running viewer) holds ``n`` rows of ``entity``: a viewer
    stopped right after the sender's flush was acknowledged may not have written them yet."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            if len(read_scalars(path).get(entity, ((),))[0]) >= n:
                return
        except (OSError, ValueError, RuntimeError):
            pass                                    # not a readable file yet
        assert time.monotonic() < deadline, f"{path} never got {n} rows of {entity}"
        time.sleep(0.2)


class SavingViewer:
    """``rerun --save FILE --port P``: the real viewer executable, receiving over gRPC like a
    viewer and writing what it got to a file (no window needed), stopped with SIGINT."""

    def __init__(self, path, port):
        self.path = path
        self.proc = subprocess.Popen([real_viewer(), "--save", str(path), "--port", str(port)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wait_listening(port)

    def stop(self):
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
