"""The inverse_dynamics node run with per-callback timestamps, for ``bench_node.py --trace``/``--arms``.

The process runs the node's own class (``InverseDynamicsNode``, subclassed only to take times) and
its own spin loop, one node or several in one executor. Per joint_states sample it records the
stamp, the wall time at callback entry, right after ``~/total`` went out, and at exit, and the
thread's CPU time inside the callback; it records every diagnostics callback and every pass of
the cyclic garbage collector (``gc.callbacks``). At exit it writes them to a JSON file, which
:func:`tail_causes` joins with the measuring process's receive times: for the samples at or above
the node's p99 it splits the latency into waiting before the callback, the callback up to
``~/total``, and the way out, and counts what overlapped them.
"""
from __future__ import annotations

import array
import gc
import json
import statistics
import struct
import time

STAMP = struct.Struct("<iI")
NS = 1_000_000_000


def run(ns: str, arms: int, trace_path: str, executor_kind: str, gc_mode: str, params: list[str]) -> int:
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from ledyn_ros.ros import inverse_dynamics_node as idn
    from ledyn_ros.ros.runtime import StopFlag, make_executor

    gc_events = array.array("q")            # (start ns, stop ns, generation) flattened

    def on_gc(phase, info, starts=[]):      # noqa: B006 - the pending start, kept between calls
        if phase == "start":
            starts.append(time.time_ns())
        elif starts:
            gc_events.extend((starts.pop(), time.time_ns(), info["generation"]))
    gc.callbacks.append(on_gc)

    class Traced(idn.InverseDynamicsNode):
        def __init__(self, **kwargs):
            self.samples = array.array("q")  # stamp, enter, total sent, exit, callback CPU ns
            self.diag = array.array("q")     # enter, exit
            self._t_total = 0
            super().__init__(**kwargs)
            publish_total = self._outputs.publish_total

            def total_sent(sample, record):        # the first output of a sample is ~/total
                publish_total(sample, record)
                if not self._t_total:
                    self._t_total = time.time_ns()
            self._outputs.publish_total = total_sent

        def _on_joint_states(self, data):
            t0, c0 = time.time_ns(), time.thread_time_ns()
            self._t_total = 0
            super()._on_joint_states(data)
            t1, c1 = time.time_ns(), time.thread_time_ns()
            sec, nanosec = STAMP.unpack_from(data, 4)
            self.samples.extend((sec * NS + nanosec, t0, self._t_total or t1, t1, c1 - c0))

        def _publish_diagnostics(self):
            t0 = time.time_ns()
            super()._publish_diagnostics()
            self.diag.extend((t0, time.time_ns()))

    stop = StopFlag()
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    overrides = ["--ros-args", "-r", f"joint_states:={ns}/joint_states", "-p", f"executor:={executor_kind}"]
    for p in params:
        overrides += ["-p", p]
    spaces = [ns] if arms == 1 else [f"{ns}/arm{k}" for k in range(1, arms + 1)]
    nodes = [Traced(namespace=space, cli_args=overrides) for space in spaces]
    executor = make_executor(executor_kind)
    for node in nodes[1:]:
        executor.add_node(node)
    # as the node's own _spin: the start-up's objects out of the collector, then its spin loop
    gc.collect()
    gc.freeze()
    if gc_mode == "off":
        gc.disable()
    del gc_events[:]                         # the passes of the start-up (the collect above) are not the run's
    try:
        idn.spin_until_stopped(nodes[0], executor, stop)
    finally:
        with open(trace_path, "w") as f:
            json.dump({"nodes": {n.get_namespace(): {"samples": n.samples.tolist(), "diag": n.diag.tolist()}
                                 for n in nodes},
                       "gc": gc_events.tolist(), "gc_mode": gc_mode, "threads_cpu_s": thread_cpu()}, f)
        for node in nodes:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
        stop.restore()
    return 0


def thread_cpu() -> dict:
    """{thread name: CPU seconds (user + system)} of this process's threads (same names summed)."""
    import os
    out = {}
    tick = os.sysconf("SC_CLK_TCK")
    for tid in os.listdir("/proc/self/task"):
        try:
            with open(f"/proc/self/task/{tid}/comm") as f:
                name = f.read().strip()
            with open(f"/proc/self/task/{tid}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue
        out[name] = round(out.get(name, 0.0) + (int(fields[11]) + int(fields[12])) / tick, 2)
    return out


def _spans(flat, width):
    return [tuple(flat[i:i + width]) for i in range(0, len(flat), width)]


def _overlaps(spans, lo, hi):
    return any(a < hi and b > lo for a, b, *_ in spans)


def tail_causes(trace: dict, space: str, received: dict, first: int, last: int) -> dict:
    """Where the latency of ``space``'s node goes, from its trace and ``received`` ({stamp: receive
    ns} of its ~/total at the measuring process), for stamps in [first, last]: medians (ms) of each
    part over all samples and over the tail (latency ≥ p99), and how many tail samples a GC pass,
    a diagnostics callback, or the previous sample's callback still running at the stamp overlapped."""
    node = trace["nodes"][space]
    rows = _spans(node["samples"], 5)
    diag = _spans(node["diag"], 2)
    gcs = _spans(trace["gc"], 3)
    parts = []
    prev_exit = 0
    for stamp, enter, total, leave, cpu in rows:
        rx = received.get(stamp)
        if rx is not None and first <= stamp <= last:
            parts.append({"latency": rx - stamp, "before_callback": enter - stamp, "to_total": total - enter,
                          "way_out": rx - total, "callback": leave - enter, "callback_cpu": cpu,
                          "behind_previous": prev_exit > stamp,
                          "gc": _overlaps(gcs, stamp, rx), "diagnostics": _overlaps(diag, stamp, rx)})
        prev_exit = leave
    if not parts:
        return {"samples": 0}
    lat = sorted(p["latency"] for p in parts)
    p99 = lat[min(len(lat) - 1, int(round(0.99 * (len(lat) - 1))))]
    tail = [p for p in parts if p["latency"] >= p99]
    keys = ("latency", "before_callback", "to_total", "way_out", "callback", "callback_cpu")

    def medians(group):
        return {k: round(statistics.median(p[k] for p in group) * 1e-6, 4) for k in keys}
    return {"samples": len(parts), "p99_ms": p99 * 1e-6, "all_median_ms": medians(parts),
            "tail": len(tail), "tail_median_ms": medians(tail),
            "tail_behind_previous": sum(p["behind_previous"] for p in tail),
            "tail_gc": sum(p["gc"] for p in tail), "tail_diagnostics": sum(p["diagnostics"] for p in tail),
            "all_behind_previous": sum(p["behind_previous"] for p in parts),
            "diagnostics_ms_max": max((b - a for a, b in diag), default=0) * 1e-6,
            "gc_passes": len(gcs), "gc_ms_max": max((b - a for a, b, _ in gcs), default=0) * 1e-6,
            "gc_passes_by_generation": [sum(1 for *_, g in gcs if g == k) for k in range(3)],
            "threads_cpu_s": trace.get("threads_cpu_s")}
