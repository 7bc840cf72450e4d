"""``ledyn_live --one-process``: the live loop's nodes in this one process, on one executor.

The same nodes as the processes of :func:`ledyn_ros.experiments.live.plan` — each built from the
``--ros-args`` its command line would carry (``Node(cli_args=...)``: the same names, parameters,
remappings, topics and QoS, so an outside subscriber sees the same graph and the same diagnostics)
— and ledyn_live's monitor, all on one EventsExecutor, spun by the sim's real-time loop between its
physics passes (``SimArmNode.run``). What one process saves:

- one interpreter instead of four, one DDS participant: the messages between the nodes stay in the
  process (Fast DDS delivers them without a transport; rclpy has no intra-process option of its own,
  unlike rclcpp);
- the clock: the sim hands each tick to the time sources of the ``use_sim_time`` nodes here
  directly (``TimeSource.clock_callback``, what their ``/clock`` subscription would do with the
  message), and those subscriptions are dropped; ``/clock`` is still published for readers outside;
- the catch-up: after a burst of passes the sim serves every node's queued inputs
  (``SimArmNode.input_counts``), not only its own.

The nodes log to this process's console (there are no child logs); Ctrl-C or SIGTERM stops the loop
after the pass it is in, then every node is closed (the node's bag, the Rerun sinks).
"""
from __future__ import annotations

import gc
import os
import sys
import time
import traceback

from .live import ESTIMATOR, NODE, SIM, STATUS_PERIOD_S, Monitor, print_status

# executable -> (module, class): the node each process of the plan runs
NODE_CLASSES = {
    "sim_arm": ("ledyn_ros.ros.sim_arm_node", "SimArmNode"),
    "inverse_dynamics": ("ledyn_ros.ros.inverse_dynamics_node", "InverseDynamicsNode"),
    "trajectory_publisher": ("ledyn_ros.ros.trajectory_publisher", "TrajectoryPublisher"),
    "payload_estimator": ("ledyn_ros.ros.payload_estimator_node", "PayloadEstimatorNode"),
}
# what ledyn_live's options become here that cannot be what they are with child processes
REFUSED = {"out": "--out: with --one-process there are no child processes and no child logs: the nodes "
                  "log to this console",
           "plots": "--estimate-payload with --rerun: the payload plots (doc/payload.md) are drawn from the "
                    "processes' statuses; drop --one-process for them"}


def refusal(args) -> str | None:
    """Why ``args`` cannot run in one process (a message naming the option), or None."""
    if args.out is not None:
        return REFUSED["out"]
    if args.estimate_payload and args.rerun:
        return REFUSED["plots"]
    return None


def _node_class(executable: str):
    import importlib
    module, name = NODE_CLASSES[executable]
    return getattr(importlib.import_module(module), name)


def feed_clock(sim, nodes) -> int:
    """The sim's clock ticks handed to the time sources of ``nodes`` (those on sim time) directly,
    their ``/clock`` subscriptions dropped; how many nodes are fed."""
    from rosgraph_msgs.msg import Clock
    feeds = []
    for node in nodes:
        source = getattr(node, "_time_source", None)      # rclpy's; without it the node keeps /clock
        sub = getattr(source, "_clock_sub", None)
        if source is None or sub is None or not source.ros_time_is_active:
            continue
        node.destroy_subscription(sub)
        source._clock_sub = None
        feeds.append(source.clock_callback)
    if feeds:
        msg = Clock()

        def feed(sec: int, nanosec: int):
            msg.clock.sec, msg.clock.nanosec = sec, nanosec
            for f in feeds:
                f(msg)
        sim.clock_feeds.append(feed)
    return len(feeds)


def _counts(nodes: dict, monitor) -> list:
    """The inputs each node other than the sim has taken, as callables (the sim's catch-up drains them)."""
    out = [lambda: monitor.taken]
    if NODE in nodes:
        out.append(nodes[NODE].received_total)
    if ESTIMATOR in nodes:
        est = nodes[ESTIMATOR]
        out.append(lambda: getattr(est, "_received", 0) + getattr(est, "_malformed", 0))
    return out


def run(procs, robot, args) -> int:
    """The loop of ``procs`` in this process until ``args.duration`` (0: a signal); the exit status
    (0: ran and stopped cleanly; 1: a node failed to start or raised, named)."""
    import rclpy
    from rclpy.clock import Clock, ClockType
    from rclpy.signals import SignalHandlerOptions

    from ..ros.runtime import StartupError, StopFlag, make_executor

    stop = StopFlag()                         # SIGINT/SIGTERM: the loop ends after its pass
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    nodes: dict = {}
    monitor = None
    failed = None
    try:
        for p in procs:
            try:
                nodes[p.executable] = _node_class(p.executable)(cli_args=p.ros_args())
            except StartupError as exc:
                failed = f"{p.executable}: {exc}"
                break
            print(f"ledyn_live: {p.executable} in this process (pid {os.getpid()}): {p.command_line()}",
                  flush=True)
        if failed is None:
            sim = nodes[SIM]
            monitor = Monitor(robot, args.payload, args.payload_com, own_executor=False)
            fed = feed_clock(sim, [n for name, n in nodes.items() if name != SIM])
            sim.input_counts.extend(_counts(nodes, monitor))
            sim._warned_slow = True           # the console's one warning is ledyn_live's (print_status)
            executor = make_executor("events")
            for name, node in nodes.items():
                if name != SIM:
                    executor.add_node(node)   # the sim adds itself when its loop starts
            executor.add_node(monitor.node)
            steady = Clock(clock_type=ClockType.STEADY_TIME)
            t0 = time.monotonic()
            monitor.node.create_timer(STATUS_PERIOD_S, lambda: print_status(monitor, time.monotonic() - t0),
                                      clock=steady)
            if args.duration:
                def _end():
                    stop.stopped = True
                monitor.node.create_timer(args.duration, _end, clock=steady)
            print(f"ledyn_live: one process, one executor; the clock handed to {fed} node(s) directly; "
                  + (f"stopping after {args.duration:g} s" if args.duration else "Ctrl-C stops everything"),
                  flush=True)
            nodes["trajectory_publisher"].start()
            gc.collect()
            gc.freeze()                       # as the node does: the start-up's objects never die
            sim.run(executor, stop)
    except (KeyboardInterrupt, SystemExit):
        pass
    except Exception:  # noqa: BLE001 - a node's callback raised: named, everything still closed
        failed = "a node raised:\n" + traceback.format_exc()
    finally:
        for name in reversed(list(nodes)):
            node = nodes[name]
            try:
                close = getattr(node, "close", None)
                if close is not None:
                    close()
                node.destroy_node()
            except Exception as exc:  # noqa: BLE001 - the others are closed whatever happens here
                failed = failed or f"{name}: closing: {exc}"
        if monitor is not None:
            monitor.close()
        rclpy.try_shutdown()
        stop.restore()
    if failed is not None:
        print(f"ledyn_live: {failed}", file=sys.stderr, flush=True)
        return 1
    print(f"ledyn_live: {', '.join(nodes)} stopped cleanly", flush=True)
    return 0
