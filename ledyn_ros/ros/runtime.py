"""What every long-running executable of ``ledyn_ros.ros`` shares: start-up errors, SIGINT/SIGTERM
handling that never interrupts a callback, and the executor choice."""
from __future__ import annotations

import signal
import sys

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

EXECUTORS = ("events", "single_threaded")


class StartupError(Exception):
    """A bad parameter or argument at start-up; the message names it. The process exits with 2."""


def make_executor(kind: str):
    """rclpy's EventsExecutor ("events", much faster here) or the SingleThreadedExecutor."""
    if kind == "events":
        from rclpy.experimental import EventsExecutor
        return EventsExecutor()
    return SingleThreadedExecutor()


class StopFlag:
    """SIGINT/SIGTERM set it; spin loops test it at every turn.

    rclpy's own handlers shut the context down from another thread, possibly in the middle of a
    callback, whose next publish then raises; here the context is shut down only after spinning
    stopped, so a signal never interrupts a sample half-published.
    """

    def __init__(self):
        self.stopped = False
        self.previous = {sig: signal.signal(sig, self._handler) for sig in (signal.SIGINT, signal.SIGTERM)}

    def _handler(self, signum, frame):
        self.stopped = True

    def restore(self):
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)


def run_node(name: str, make_node, spin, argv=None) -> int:
    """init rclpy (without its signal handlers), build the node, ``spin(node, stop)`` until a
    signal, then close (``node.close()`` if it has one), destroy and shut down. Exit status: 0, or
    2 with the message on stderr when ``make_node`` raises StartupError."""
    stop = StopFlag()
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    node = None
    try:
        try:
            node = make_node()
        except StartupError as exc:
            print(f"{name}: {exc}", file=sys.stderr)
            return 2
        spin(node, stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            close = getattr(node, "close", None)
            if close is not None:
                close()
            node.destroy_node()
        rclpy.try_shutdown()
        stop.restore()
    return 0
