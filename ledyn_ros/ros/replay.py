"""``replay BAG``: play a bag's recorded inputs back onto their topics, like ``ros2 bag play``.

    replay bags/ledyn_20261214_120000_000000 [--rate 2.0] [--topics joint_states payload]
           [--wait-for-subscribers 5] [--delay 0.5] [--remap joint_states:=/arm/joint_states]

By default the node's inputs (topics named ``joint_states``, ``reference``, ``payload``) are played,
so the node - with another model or payload setting - can be run again on a recorded run. The
recorded CDR bytes are published unchanged (header stamps as recorded), at the recorded pace
(log-time differences) divided by ``--rate``, with the QoS recorded in the bag's
``offered_qos_profiles`` (the payload stays latched). The bag is streamed, not loaded.
SIGINT/SIGTERM stop the playback cleanly.
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

import rclpy
import yaml
from rclpy.duration import Duration
from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from ..bags.reader import BagError, BagStream
from ..bags.topics import INPUT_KINDS, topic_kind
from .recorder_node import message_class


def qos_from_metadata(text: str) -> QoSProfile:
    """The first offered profile of a channel (rosbag2 v8 YAML, integers or names); reliable,
    volatile, depth 100 when there is none."""
    default = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                         reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
    try:
        profiles = yaml.safe_load(text) if text else None
    except yaml.YAMLError:
        return default
    if not isinstance(profiles, list) or not profiles or not isinstance(profiles[0], dict):
        return default
    p = profiles[0]

    def enum(cls, key, fallback):
        v = p.get(key)
        try:
            if isinstance(v, str):
                return cls[v.upper()]
            return cls(int(v)) if v is not None else fallback
        except (KeyError, ValueError, TypeError):
            return fallback

    def duration(key):
        d = p.get(key) or {}
        try:
            sec, nsec = int(d.get("sec", 0)), int(d.get("nsec", 0))
        except (TypeError, ValueError, AttributeError):
            return Duration()
        if sec >= 9223372036 or sec < 0:
            return Duration()          # infinite: leave it at the default
        return Duration(seconds=sec, nanoseconds=nsec)

    try:
        depth = max(1, int(p.get("depth", 100) or 100))
    except (TypeError, ValueError):
        depth = 100
    return QoSProfile(history=enum(HistoryPolicy, "history", HistoryPolicy.KEEP_LAST), depth=max(depth, 10),
                      reliability=enum(ReliabilityPolicy, "reliability", ReliabilityPolicy.RELIABLE),
                      durability=enum(DurabilityPolicy, "durability", DurabilityPolicy.VOLATILE),
                      liveliness=enum(LivelinessPolicy, "liveliness", LivelinessPolicy.AUTOMATIC),
                      deadline=duration("deadline"), lifespan=duration("lifespan"),
                      liveliness_lease_duration=duration("liveliness_lease_duration"))


def _parse(argv):
    p = argparse.ArgumentParser(prog="replay", description=__doc__.split("\n")[0])
    p.add_argument("bag", help="rosbag2 MCAP folder or .mcap file")
    p.add_argument("--rate", type=float, default=1.0, help="playback speed factor (default 1)")
    p.add_argument("--topics", nargs="+", help="topics to play (default: joint_states, reference, payload)")
    p.add_argument("--remap", nargs="+", default=[], metavar="FROM:=TO", help="publish FROM on TO")
    p.add_argument("--wait-for-subscribers", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds until every played topic has a subscriber")
    p.add_argument("--delay", type=float, default=0.0, metavar="S", help="sleep S seconds before playing")
    a = p.parse_args(argv)
    if not a.rate > 0:
        p.error("--rate must be > 0")
    return a


def main(args=None) -> int:
    argv = list(sys.argv if args is None else args)
    cli = _parse(rclpy.utilities.remove_ros_args(argv)[1:])
    try:
        stream = BagStream(cli.bag)
    except BagError as exc:
        print(f"replay: {exc}", file=sys.stderr)
        return 1
    remap = {}
    for r in cli.remap:
        if ":=" not in r:
            print(f"replay: --remap wants FROM:=TO, got {r!r}", file=sys.stderr)
            return 2
        a, b = r.split(":=", 1)
        remap[a.strip("/")] = b
    wanted = {t.strip("/") for t in cli.topics} if cli.topics else None

    def plays(topic: str) -> bool:
        return topic.strip("/") in wanted if wanted is not None else topic_kind(topic) in INPUT_KINDS

    stop = threading.Event()
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    node = rclpy.create_node("replay")
    pubs: dict[int, object] = {}
    counts: dict[str, int] = {}
    t0_log = t0_wall = None
    try:
        # publishers for every played channel found in the summary-less stream, made lazily;
        # the first pass over the header records finds the channels before their messages
        if cli.delay > 0:
            stop.wait(cli.delay)
        waited = False
        for m in stream.messages():
            if stop.is_set():
                break
            if not plays(m.topic):
                continue
            pub = pubs.get(m.channel_id)
            if pub is None:
                ch = stream.channels[m.channel_id]
                try:
                    cls = message_class(m.type_name)
                except (ImportError, AttributeError, ValueError):
                    node.get_logger().error(f"{m.topic}: type {m.type_name} not installed; skipped")
                    pubs[m.channel_id] = False
                    continue
                out_topic = remap.get(m.topic.strip("/"), m.topic)
                pub = node.create_publisher(cls, out_topic, qos_from_metadata(ch.metadata.get("offered_qos_profiles", "")))
                pubs[m.channel_id] = pub
                node.get_logger().info(f"playing {m.topic} -> {out_topic} ({m.type_name})")
            if pub is False:
                continue
            if not waited and cli.wait_for_subscribers > 0:
                # wait for the topics already known (the node's inputs are all in the first chunk)
                for cid, ch in stream.channels.items():
                    if plays(ch.topic) and cid not in pubs:
                        try:
                            cls = message_class(stream.schemas[ch.schema_id].name)
                            out_topic = remap.get(ch.topic.strip("/"), ch.topic)
                            pubs[cid] = node.create_publisher(
                                cls, out_topic, qos_from_metadata(ch.metadata.get("offered_qos_profiles", "")))
                        except (ImportError, AttributeError, ValueError, KeyError):
                            pubs[cid] = False
                deadline = time.monotonic() + cli.wait_for_subscribers
                while not stop.is_set() and time.monotonic() < deadline and not all(
                        p.get_subscription_count() > 0 for p in pubs.values() if p):
                    time.sleep(0.02)
                waited = True
            if t0_log is None:
                t0_log, t0_wall = m.log_time, time.monotonic()
            target = t0_wall + (m.log_time - t0_log) * 1e-9 / cli.rate
            delay = target - time.monotonic()
            if delay > 0 and stop.wait(delay):
                break
            pub.publish(m.data)
            counts[m.topic] = counts.get(m.topic, 0) + 1
        for p in pubs.values():
            if p:
                try:
                    p.wait_for_all_acked(Duration(seconds=2.0))
                except Exception:  # noqa: BLE001 - best effort publishers have nothing to ack
                    pass
        rep = stream.report
        if not rep.complete:
            print(f"replay: warning: {rep.summary()}", file=sys.stderr)
        print("replay: " + (", ".join(f"{t}: {n}" for t, n in counts.items()) or "nothing played")
              + (" (stopped)" if stop.is_set() else ""), flush=True)
        return 0 if counts or rep.messages else 1
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


if __name__ == "__main__":
    sys.exit(main())
