"""``recorder``: record named topics into a new rosbag2 MCAP bag (a small ``ros2 bag record``).

    recorder joint_states /inverse_dynamics/total ... [--bag-dir bags] [--prefix ledyn]
             [--chunk-seconds 0.5] [--chunk-size 262144] [--ros-args -p topics:=[a,b] ...]

Topics come from the command line and/or the parameter ``topics``; each is subscribed as soon as
a publisher of it appears (its type and offered QoS are taken from the graph, so late publishers
are fine). Log time = receive time (system clock), publish time = the header stamp (receive time
for types without a header or a zero stamp).

SIGINT / SIGTERM: stop taking new work, hand every message already delivered to its callback,
close the bag (summary, index, metadata.yaml) and exit 0. SIGKILL loses at most the open chunk
(about ``chunk_seconds``). An unwritable ``bag_dir`` or a full disk: a clear error, exit 1 after
the stop signal (the process does not crash while it runs).
"""
from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from ..bags.stamps import stamp_ns
from .params import RECORDER
from .recording import BagRecorder, record_topics_iter
from .runtime import StartupError


def message_class(type_name: str):
    """The rclpy class for ``pkg/msg/Type``."""
    pkg, sub, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.{sub}"), name)


def subscription_qos(offered: list[QoSProfile], depth: int = 1000) -> QoSProfile:
    """Like rosbag2: reliable / transient-local only when every publisher offers it."""
    reliable = bool(offered) and all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = bool(offered) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def stamp_of(msg) -> int | None:
    header = getattr(msg, "header", None)
    stamp = getattr(header, "stamp", None)
    if stamp is None:
        return None
    ns = stamp_ns(stamp)
    return ns if ns > 0 else None


class RecorderNode(Node):
    def __init__(self, topics: list[str], overrides: dict, **kwargs):
        super().__init__("recorder", **kwargs)
        p = RECORDER.declare(self, overrides)
        self.wanted = [self._full(t) for t in record_topics_iter(list(topics) + p["topics"])]
        if not self.wanted:
            raise SystemExit("recorder: no topics given (command line or parameter 'topics')")
        self.rec = BagRecorder(p["bag_dir"], p["prefix"], chunk_size=p["chunk_size"],
                               chunk_seconds=p["chunk_seconds"], logger=self.get_logger())
        self.received = 0
        self.write_failures = 0
        self._subs = {}
        self._reported_error = None
        self.get_logger().info(f"bag {self.rec.path}; waiting for {', '.join(self.wanted)}")
        self.create_timer(0.1, self.discover)
        self.discover()

    def _full(self, topic: str) -> str:
        try:
            return self.resolve_topic_name(topic)
        except Exception:  # noqa: BLE001
            return topic if topic.startswith("/") else "/" + topic

    def discover(self) -> None:
        if len(self._subs) == len(self.wanted):
            return
        types = dict(self.get_topic_names_and_types())
        for topic in self.wanted:
            if topic in self._subs or topic not in types or not types[topic]:
                continue
            type_name = types[topic][0]
            try:
                cls = message_class(type_name)
            except (ImportError, AttributeError, ValueError):
                self.get_logger().error(f"{topic}: type {type_name} is not installed; not recorded")
                self._subs[topic] = None
                continue
            offered = [i.qos_profile for i in self.get_publishers_info_by_topic(topic)]
            self.rec.add_topic(topic, cls, offered or None)
            self._subs[topic] = self.create_subscription(
                cls, topic, lambda msg, t=topic: self.on_message(t, msg), subscription_qos(offered))
            self.get_logger().info(f"recording {topic} ({type_name})")

    def on_message(self, topic: str, msg) -> None:
        now = time.time_ns()
        self.received += 1
        if not self.rec.write(topic, msg, now, stamp_of(msg) or now):
            self.write_failures += 1
            if self.rec.error != self._reported_error:
                self._reported_error = self.rec.error
                self.get_logger().error(f"not recorded: {self.rec.error}")


def _parse(argv: list[str]):
    p = argparse.ArgumentParser(prog="recorder", description=__doc__.split("\n")[0])
    p.add_argument("topics", nargs="*", help="topics to record")
    p.add_argument("--bag-dir", dest="bag_dir")
    p.add_argument("--prefix")
    p.add_argument("--chunk-size", dest="chunk_size", type=int)
    p.add_argument("--chunk-seconds", dest="chunk_seconds", type=float)
    return p.parse_args(argv)


def main(args=None) -> int:
    argv = list(sys.argv if args is None else args)
    cli = _parse(rclpy.utilities.remove_ros_args(argv)[1:])
    overrides = {k: v for k, v in vars(cli).items() if k != "topics" and v is not None}
    stop = threading.Event()

    def on_signal(signum, _frame):
        stop.set()

    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    node = None
    try:
        node = RecorderNode(cli.topics, overrides)
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.is_set():
            executor.spin_once(timeout_sec=0.05)
        # drain: everything the middleware already delivered goes into the bag
        quiet, deadline = 0, time.monotonic() + 3.0
        while quiet < 3 and time.monotonic() < deadline:
            before = node.received
            executor.spin_once(timeout_sec=0.05)
            quiet = quiet + 1 if node.received == before else 0
        ok = node.rec.close()
        counts = ", ".join(f"{t}: {n}" for t, n in node.rec.counts.items())
        if ok:
            print(f"recorder: bag {node.rec.path} closed ({counts or 'no messages'})", flush=True)
        else:
            print(f"recorder: error: {node.rec.error} (recorded before it: {counts or 'nothing'})",
                  file=sys.stderr, flush=True)
        return 0 if ok else 1
    except StartupError as exc:
        print(f"recorder: {exc}", file=sys.stderr)
        return 2
    except SystemExit as exc:
        print(exc, file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.rec.close()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    sys.exit(main())
