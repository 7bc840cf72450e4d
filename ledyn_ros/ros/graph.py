"""Who publishes a node's configuration inputs (payload, robot_description), from the node's
cached view of the ROS graph, never waited for in a callback.

rclpy hands no publisher identity with a message, so a message is taken only while every
publisher matched on its topic is allowed. A publisher's data can outrun its discovery (its
endpoint, or its node's name, not yet in the graph): such a message is kept, in arrival order, and
decided again by a timer on the steady clock every ``RECHECK_S`` until the publishers are known or
``WAIT_S`` passed (then decided with what is known: unknown is not allowed). Nothing sleeps.
"""
from __future__ import annotations

import time
from collections import deque

from rclpy.clock import Clock, ClockType

from ledyn_ros.pipeline.reasons import Reason, Rejected

UNKNOWN_NODE_NAME = "_NODE_NAME_UNKNOWN_"      # what the ROS graph reports for a node not yet discovered
RECHECK_S = 0.05                               # how often a kept message is decided again
WAIT_S = 0.5                                   # how long a message waits for its publishers' names
MAX_KEPT = 64                                  # messages kept waiting per topic (more: refused)


def node_matches(allowed, fqn: str) -> bool:
    """Whether the node ``fqn`` (fully qualified: /ns/name) is in ``allowed``: entries starting with
    '/' are fully qualified names, the others match the node's name in any namespace."""
    name = fqn.rsplit("/", 1)[-1]
    return any(a == fqn if a.startswith("/") else a == name for a in allowed)


class Gate:
    """Decides each message of one topic (``offer(item)``): ``take(item, senders)`` when every
    publisher is allowed (``allowed`` empty: any), else ``refuse(item, Rejected)`` (unauthorized),
    in arrival order."""

    def __init__(self, node, topic: str, topic_name: str, allowed, take, refuse):
        self.node, self.topic, self.topic_name = node, topic, topic_name
        self.allowed = list(allowed)
        self._take, self._refuse = take, refuse
        self.kept: deque = deque()              # (deadline, item)
        self._timer = node.create_timer(RECHECK_S, self._recheck, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._timer.cancel()

    def _senders(self):
        """(known, fully qualified names of the publishers) from the graph cache, now."""
        infos = self.node.get_publishers_info_by_topic(self.topic_name)
        # a publisher's endpoint can be known before its node's name (the graph's discovery info
        # comes on a topic of its own): such a message waits for that name
        unnamed = any(i.node_name == UNKNOWN_NODE_NAME for i in infos)
        fqns = sorted({(i.node_namespace.rstrip("/") + "/" + i.node_name) for i in infos
                       if i.node_name != UNKNOWN_NODE_NAME})
        return (not unnamed and (bool(fqns) or not self.allowed)), fqns

    def _decide(self, item, final: bool) -> bool:
        known, fqns = self._senders()
        if not known and not final:
            return False
        allowed = self.allowed
        if not allowed:
            self._take(item, ",".join(fqns) or "(unknown)")
            return True
        bad = [f for f in fqns if not node_matches(allowed, f)]
        if bad or not fqns:
            self._refuse(item, Rejected(Reason.UNAUTHORIZED, f"{self.topic} from {', '.join(bad) or 'an unknown publisher'}, "
                                                            f"not in {self.topic}_publishers {allowed}"))
        else:
            self._take(item, ",".join(fqns))
        return True

    def offer(self, item) -> None:
        if not self.kept and self._decide(item, final=False):
            return
        if len(self.kept) >= MAX_KEPT:
            self._refuse(item, Rejected(Reason.UNAUTHORIZED, f"{self.topic}: {MAX_KEPT} messages already wait "
                                                            "for their publishers to be known"))
            return
        self.kept.append((time.monotonic() + WAIT_S, item))
        if self._timer.is_canceled():
            self._timer.reset()

    def _recheck(self) -> None:
        while self.kept:
            deadline, item = self.kept[0]
            if not self._decide(item, final=time.monotonic() >= deadline):
                break
            self.kept.popleft()
        if not self.kept:
            self._timer.cancel()
