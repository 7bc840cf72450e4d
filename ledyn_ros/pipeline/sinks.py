"""What takes answered samples: one small protocol for the bag recorder, the Rerun viewer and the
node's publishers, and :class:`Sinks`, the set of them that keeps the torques going when one
fails. ROS-free (the ROS sinks live in ``ledyn_ros.ros.node_outputs``)."""
from __future__ import annotations

from typing import Protocol, runtime_checkable


@runtime_checkable
class Sink(Protocol):
    """``take(sample)`` is called once per answered sample (a ``session.Sample``) after ~/total went
    out; ``sample.parts`` is None when the split overflowed (then only the total exists).
    ``wants_split``: whether it needs the split of every sample (a bag, a viewer), so the split
    is computed even when no topic reader asks for it. ``status``: one line for diagnostics."""
    wants_split: bool

    def take(self, sample) -> None: ...

    def close(self) -> None: ...

    @property
    def status(self) -> str: ...


class Sinks:
    """The sinks of a node, in order. A sink whose ``take`` raises is closed and dropped (its
    status kept, said through ``log(level, text)``): a viewer problem never stops the torques."""

    def __init__(self, log=None):
        self._log = log or (lambda level, text: None)
        self.items: dict[str, Sink] = {}
        self.closed: dict[str, str] = {}       # name -> the status it had when it was dropped
        self.wants_split = False

    def add(self, name: str, sink: Sink) -> None:
        self.items[name] = sink
        self.closed.pop(name, None)
        self._update()

    def _update(self) -> None:
        self.wants_split = any(s.wants_split for s in self.items.values())

    def get(self, name: str):
        return self.items.get(name)

    def status(self, name: str, default: str = "off") -> str:
        s = self.items.get(name)
        return s.status if s is not None else self.closed.get(name, default)

    def take(self, sample) -> None:
        for name, sink in tuple(self.items.items()):
            try:
                sink.take(sample)
            except Exception as exc:  # noqa: BLE001 - whatever a sink raises must not stop the torques
                self._log("error", f"{name} sink failed, stopped: {exc}")
                self.drop(name, f"error: {exc}")

    def drop(self, name: str, status: str | None = None) -> None:
        sink = self.items.pop(name, None)
        if sink is None:
            return
        self.closed[name] = status or sink.status
        self._update()
        try:
            sink.close()
        except Exception as exc:  # noqa: BLE001
            self._log("error", f"closing the {name} sink: {exc}")

    def close(self) -> None:
        for name in tuple(self.items):
            self.drop(name)
