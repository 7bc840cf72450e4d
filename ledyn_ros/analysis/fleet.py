"""Bags -> tables as tasks: planned once, run in this process or on a Dask cluster, merged exactly.

    tasks = plan(refs, target_bytes=TARGET_BYTES)     # a task per bag, or per range of MCAP chunks
    for result in run_tasks(tasks, options):           # in order, in-process (no Dask) ...
        ...
    for result in run_tasks(tasks, options, workers=2):            # ... or on a LocalCluster
    for result in run_tasks(tasks, options, scheduler="tcp://h:8786"):  # ... or an existing cluster

**Planning** (``plan``). A SQLite3 or ROS 1 bag, an MCAP bag without a usable summary (unfinished,
truncated: ``reader.read_summary`` says None) and an MCAP bag no larger than ``target_bytes`` are
one task each, read sequentially as ever. A larger MCAP bag is cut into ranges of whole chunks of
about ``target_bytes`` each (a fixed size, never derived from the number of workers, so the tasks
and therefore the tables are the same whoever runs them). Each range *owns* its chunks and reads
around them, fed as context (``owned=False``: it moves the streaming state, nothing is counted):

- **warm-up**: the chunks before the range, back until they hold ``warmup`` messages (default
  ``bag_tables.STATE_WINDOW`` = 4096, or the q̈ window if larger) of every analysed channel that
  has messages in the range — the join windows of ``RunAnalysis`` (its states by stamp, its pending
  outputs, the last joint state for the backward q̈), the q̈ windows, last stamps and gap state of
  ``StatesAnalysis`` are then those of the unsplit run at the first owned message;
- **tail**: the chunks after it, on until they hold ``tail`` messages (default 4·OUTPUT_WINDOW =
  256, or the q̈ window if larger) of each of those channels — the late parts of owned samples and
  the states after them that the non-causal q̈ needs;
- **the payload in effect** at the range's start: the chunks before the warm-up that hold payload
  messages (found by the chunk index's message index offsets, however far back), newest first,
  read only for their payload messages until one holds a payload that is taken (a refused one
  does not change the payload in effect).

The messages per channel per chunk come from the chunk index alone (the sizes of the message
index records), so planning reads only each file's summary. Exactly when a split equals the
unsplit run is stated and tested in doc/fleet.md.

**Running** (``run_task``): a task is small and picklable (the bag's reference, its chunk spans,
its summary without the chunk list, its owned byte span); the worker loads the model from
``Options`` (a name or path and options, cached per process), reads its chunks, and returns a
``TaskResult`` of small picklable results (``RunResult``, ``StatesResult``, ``ReadReport``)
whose ``merge`` is exact and order-independent. ``run_tasks`` runs the same tasks either way: in
order in this process, or through ``distributed`` (a ``LocalCluster`` of processes with one
thread each on 127.0.0.1, or a scheduler's address), results taken as they complete. A worker
that dies is replaced and its tasks rerun by Dask's scheduler (up to its ``allowed-failures``).
"""
from __future__ import annotations

import functools
import logging
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Iterable, Iterator

from ..bags.locations import bag_name
from ..bags.reader import BagError, BagSummary, ChunkSpan, ChunkStream, read_summary, resolve_mcap
from ..bags.sources import open_bag
from ..bags.storage import storage_of
from ..bags.topics import DECODED, OUTPUT_KINDS, PAYLOAD, topic_kind
from ..dynamics import LedynError, load_model
from . import acceleration
from .bag_tables import OUTPUT_WINDOW, STATE_WINDOW, Recompute, RunAnalysis
from .states import StatesAnalysis

TARGET_BYTES = 64 * 2**20      # owned bytes per task of a large MCAP bag (fixed; see the module doc)
CONNECT_TIMEOUT = 10           # seconds to reach a --scheduler before giving up
JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
PAYLOAD_CHUNKS = 64            # chunks with payload messages looked at before a range, newest first
PLAN_THREADS = 16              # bags whose summaries are read at once while planning (I/O bound)

log = logging.getLogger(__name__)


class FleetError(Exception):
    """The cluster could not be used (unreachable scheduler, a task that failed for good)."""


# ----------------------------------------------------------------------------------------------
# What is analysed, and with what
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Options:
    """Everything a worker needs to analyse a task, as plain values (no model, no file)."""
    bin_width: float = 0.25
    model: str | None = None
    root: str | None = None
    tip: str | None = None
    payload_model: str = "paper"
    payload: tuple | None = None
    qdd_method: str = "central"
    qdd_window: int | None = None
    max_gap: float = 0.5
    joint_states_topics: tuple | None = None
    parquet: str | None = None        # --parquet DIR: each task writes its part there
    storage_options: tuple = ()       # (key, value) of --storage-options (for a remote --parquet DIR)

    @classmethod
    def from_args(cls, args) -> "Options":
        topics = tuple(args.joint_states_topic) if args.joint_states_topic else None
        return cls(args.bin_width, args.model, args.root, args.tip, args.payload_model, args.payload,
                   args.qdd_method, args.qdd_window, args.max_gap, topics,
                   str(args.parquet) if args.parquet else None,
                   tuple(sorted((getattr(args, "storage_options", None) or {}).items())))

    @property
    def window(self) -> int:
        return acceleration.window_of(self.qdd_method, self.qdd_window)

    @property
    def wanted(self) -> set[str] | None:
        """The JointState topics the states analysis takes, without slashes (None: every one)."""
        return {t.strip("/") for t in self.joint_states_topics} if self.joint_states_topics else None


# A local cluster's workers log only what is fatal: closing a cluster races the workers' heartbeats
# against the scheduler's exit, and distributed logs the lost heartbeat as an ERROR with a
# traceback after every result is in. What a task raises still reaches the client.
WORKER_LOG_LEVEL = logging.CRITICAL
# A task that raised is run again this many times before the run fails: a worker killed under a
# running task is rescheduled by Dask anyway (KilledWorker after 3 deaths); a task cancelled on a
# worker being replaced can come back as a RuntimeError from distributed's event loop instead.
TASK_RETRIES = 2


def local_cluster(workers: int):
    """The ``--workers`` cluster: ``workers`` processes of one thread each on 127.0.0.1, no
    dashboard, workers logging only what is fatal (``WORKER_LOG_LEVEL``)."""
    from distributed import LocalCluster
    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                        dashboard_address=None, silence_logs=WORKER_LOG_LEVEL)


@functools.lru_cache(maxsize=8)
def cached_model(name: str, root: str | None = None, tip: str | None = None):
    """The model ``name`` (with ``root``/``tip``), loaded once per process; raises LedynError/OSError."""
    return load_model(name, **{k: v for k, v in (("root", root), ("tip", tip)) if v})


def route(topic: str, type_name: str, with_states: bool, wanted) -> tuple:
    """(kind for the RunAnalysis or None, whether the states analysis takes it) of a topic."""
    kind = topic_kind(topic)
    kind = kind if kind in DECODED else None
    if not with_states:
        return kind, False
    if kind == PAYLOAD:
        return kind, True
    if type_name != JOINT_STATE_TYPE:
        return kind, False
    if wanted is not None:
        return kind, topic.strip("/") in wanted
    return kind, topic_kind(topic) not in OUTPUT_KINDS


# ----------------------------------------------------------------------------------------------
# Planning
# ----------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Task:
    """One unit of work: a whole bag (``owned`` None: read sequentially) or a range of its chunks."""
    bag: object                       # a BagRef or a path: what open_bag / the file opening takes
    index: int                        # the bag's position in the run
    size: int                         # the bag's bytes
    owned: tuple[int, int] | None = None        # chunk ordinals first..stop-1
    byte_span: tuple[int, int] | None = None    # the bytes of the file this task accounts for
    spans: tuple[ChunkSpan, ...] = ()           # warm-up, owned, tail chunks, file order
    payload_spans: tuple[ChunkSpan, ...] = ()   # chunks before the warm-up with payload messages, newest first
    summary: BagSummary | None = None           # schemas, channels, metadata (no chunk list)

    @property
    def order(self) -> tuple:
        """(bag index, first owned chunk): the merge's notion of "first"."""
        return (self.index, self.owned[0] if self.owned else 0)

    @property
    def owned_bytes(self) -> int:
        return self.byte_span[1] - self.byte_span[0] if self.byte_span else self.size

    def describe(self) -> str:
        if self.owned is None:
            return f"{bag_label(self.bag)} (whole)"
        return f"{bag_label(self.bag)} chunks {self.owned[0]}-{self.owned[1] - 1}"


def bag_label(bag) -> str:
    """What the tables call a bag: the BagRef's url, else the path as given."""
    return str(bag)


def _storage(bag) -> str:
    return getattr(bag, "storage", None) or storage_of(bag)


def _size(bag) -> int:
    size = getattr(bag, "size", None)
    if size is not None:
        return int(size)
    p = Path(bag)
    return sum(f.stat().st_size for f in p.iterdir() if f.is_file()) if p.is_dir() else p.stat().st_size


def _report_path(bag):
    """What a sequential read's report calls the bag (``open_bag``'s): a local bag's .mcap file,
    else the remote data file's url."""
    if isinstance(bag, (str, os.PathLike)):
        return resolve_mcap(bag)
    return resolve_mcap(bag.url) if bag.is_local else bag.data_url


def open_file(bag, summary_only: bool = False):
    """A seekable binary file of an MCAP bag: ``BagRef.open()``, else the local .mcap opened
    (``summary_only``: see ``BagRef.open``)."""
    if isinstance(bag, (str, os.PathLike)):
        return open(resolve_mcap(bag), "rb")
    return bag.open(summary_only)


def plan(refs: Iterable, target_bytes: int | None = TARGET_BYTES, warmup: int = STATE_WINDOW,
         tail: int = 4 * OUTPUT_WINDOW, options: Options | None = None,
         errors: dict | None = None, threads: int = PLAN_THREADS) -> list[Task]:
    """The tasks of the bags ``refs`` (BagRefs or paths), in bag order then chunk order; see the
    module doc. ``target_bytes`` None: one task per bag. ``options``: the analysed channels (their
    JointState topics) and the q̈ window, which widens warm-up and tail. A bag that is not one
    raises BagError naming it, or with ``errors`` (a dict) is left out with its message put
    there under its index. With remote bags among them, up to ``threads`` bags are looked at
    (storage, size, summary) at once, as a remote bag's summary takes a few requests, each a round
    trip (doc/fleet.md, benchmarks/bench_plan.py); local bags are read as fast by one thread. The
    tasks are the same whatever ``threads`` is."""
    options = options or Options()
    w = options.window + 1 if options.model else 0
    warmup, tail = max(warmup, w), max(tail, w)
    refs = list(refs)

    def look(bag):
        try:
            return _look(bag, target_bytes), None
        except (BagError, OSError) as exc:
            return None, exc
    if threads > 1 and sum(1 for b in refs if _remote(b)) > 1:
        with ThreadPoolExecutor(max_workers=min(threads, len(refs)), thread_name_prefix="ledyn-plan") as pool:
            looked = list(pool.map(look, refs))
    else:
        looked = map(look, refs)
    tasks: list[Task] = []
    for index, (bag, (seen, exc)) in enumerate(zip(refs, looked)):
        if exc is not None:
            if errors is None:
                raise BagError(str(exc)) from None
            errors[index] = str(exc) if isinstance(exc, BagError) else f"{bag_label(bag)}: cannot read: {exc}"
            continue
        size, summary = seen
        if summary is None:
            tasks.append(Task(bag, index, size))
            continue
        tasks.extend(_split(bag, index, summary, target_bytes, warmup, tail, options))
    return tasks


def _remote(bag) -> bool:
    return getattr(bag, "is_local", True) is False


def _look(bag, target_bytes: int | None) -> tuple[int, BagSummary | None]:
    """(size, summary) of a bag: the summary only of an MCAP bag larger than ``target_bytes`` (None
    when it has none usable: one task, read sequentially)."""
    storage = _storage(bag)
    size = _size(bag)
    if storage == "mcap" and target_bytes is not None and size > target_bytes:
        with open_file(bag, summary_only=True) as f:
            return size, read_summary(f)
    return size, None


def _split(bag, index: int, summary: BagSummary, target: int, warmup: int, tail: int,
           options: Options) -> list[Task]:
    chunks = summary.chunks
    wanted = options.wanted
    analysed, payload_ids = set(), set()
    for cid, ch in summary.channels.items():
        kind, to_states = route(ch.topic, summary.type_of(cid), bool(options.model), wanted)
        if kind == PAYLOAD:
            payload_ids.add(cid)
        elif kind is not None or to_states:
            analysed.add(cid)
    groups, start, acc = [], 0, 0
    for k, c in enumerate(chunks):
        acc += c.length
        if acc >= target and k + 1 < len(chunks):
            groups.append((start, k + 1))
            start, acc = k + 1, 0
    groups.append((start, len(chunks)))
    slim = replace(summary, chunks=[])
    out = []
    for g, (a, b) in enumerate(groups):
        present = {cid for c in chunks[a:b] for cid, n in c.counts if n and cid in analysed}
        lo = _reach(chunks, range(a - 1, -1, -1), present, warmup, a)
        hi = _reach(chunks, range(b, len(chunks)), present, tail, b - 1) + 1
        pay = tuple(c for c in reversed(chunks[:lo]) if any(c.count(p) for p in payload_ids))[:PAYLOAD_CHUNKS]
        first_byte = 0 if g == 0 else chunks[a].offset
        last_byte = summary.size if g == len(groups) - 1 else chunks[b].offset
        out.append(Task(bag, index, summary.size, (chunks[a].ordinal, chunks[b - 1].ordinal + 1),
                        (first_byte, last_byte), tuple(chunks[lo:hi]), pay, slim))
    return out


def _reach(chunks, walk, present: set, need: int, stay: int) -> int:
    """The last chunk index along ``walk`` needed for ``need`` messages of each channel in
    ``present`` (``stay`` when none is needed)."""
    have = dict.fromkeys(present, 0)
    pos = stay
    for k in walk:
        if all(v >= need for v in have.values()):
            break
        pos = k
        for cid, n in chunks[k].counts:
            if cid in have:
                have[cid] += n
    return pos


# ----------------------------------------------------------------------------------------------
# Running one task
# ----------------------------------------------------------------------------------------------

@dataclass
class TaskResult:
    """What a task sends back: small and picklable. ``error``: why the bag could not be read."""
    order: tuple
    report: object = None             # ReadReport
    run: object = None                # RunResult
    states: object = None             # StatesResult or None
    error: str | None = None
    owned_bytes: int = 0
    written: tuple = ()               # files the task wrote (its Parquet part)

    @property
    def index(self) -> int:
        return self.order[0]


def _analyses(task: Task, options: Options, sink=None, rows=None):
    model = cached_model(options.model, options.root, options.tip) if options.model else None
    recompute = Recompute(options.model, options.payload_model, model=model) if model else None
    run = RunAnalysis(bin_width=options.bin_width, recompute=recompute, sink=sink, order=task.order, rows=rows)
    states = None
    if model is not None:
        states = StatesAnalysis(model, options.payload_model, payload=options.payload,
                                method=options.qdd_method, window=options.qdd_window,
                                max_gap=options.max_gap, bin_width=options.bin_width,
                                order=task.order, rows=rows)
    return run, states


def run_task(task: Task, options: Options, progress: Callable[[int], None] | None = None,
             sink=None) -> TaskResult:
    """Analyse one task (see the module doc); with ``options.parquet`` its owned samples go to
    ``DIR/bag=<name>/part-<first owned chunk:08d>.parquet`` (0 for a whole bag). A bag that cannot
    be read gives a TaskResult with ``error`` set (BagError / LedynError / OSError), never an
    exception for bad input; its Parquet part is then dropped."""
    part = None
    try:
        if options.parquet:
            from .parquet import PartWriter          # pyarrow, imported only when asked
            part = PartWriter(options.parquet, bag_name(task.bag), start=task.order[1],
                              storage_options=dict(options.storage_options))
        run, states = _analyses(task, options, sink, part)
        if task.owned is None:
            stream = open_bag(task.bag, progress=progress)
            feed(stream, ((True, m) for m in stream.messages()), run, states, options)
        else:
            stream = ChunkStream(_report_path(task.bag), task.summary, progress=progress)
            with open_file(task.bag) as f:
                first, stop = task.owned
                if task.payload_spans:
                    _payload_context(stream, f, task, run, states)
                items = ((own, m) for _, own, m in stream.messages(f, task.spans, range(first, stop)))
                feed(stream, items, run, states, options)
            stream.report.bytes_read = task.owned_bytes
        written = (str(part.close()),) if part is not None and part.samples else ()
        report = stream.report
        report.order = task.order
        return TaskResult(task.order, report, run.result(), states.result() if states else None,
                          owned_bytes=task.owned_bytes, written=written)
    except BagError as exc:
        return TaskResult(task.order, error=str(exc), owned_bytes=task.owned_bytes)
    except (LedynError, OSError) as exc:
        return TaskResult(task.order, error=f"{bag_label(task.bag)}: {exc}", owned_bytes=task.owned_bytes)
    finally:
        if part is not None:
            part.abort()             # after close(): nothing left; else the unfinished part goes


def feed(stream, items, run, states, options: Options) -> None:
    """Route, decode and feed ``(owned, RawMessage)`` in file order; then finish both analyses."""
    wanted = options.wanted
    routes: dict[str, tuple] = {}
    meta_seen = False
    for owned, m in items:
        if not meta_seen and "ledyn_ros" in stream.metadata:
            run.set_metadata(stream.metadata["ledyn_ros"])
            meta_seen = True
        r = routes.get(m.topic)
        if r is None:
            r = routes[m.topic] = route(m.topic, m.type_name, states is not None, wanted)
        kind, to_states = r
        if kind is None and not to_states:
            continue
        try:
            msg = stream.decode(m)
        except Exception:  # noqa: BLE001 - an undecodable message is counted, not fatal
            if owned:
                run.rejected_names += 1
                if states is not None and to_states:
                    states.rejected["malformed"] += 1
            continue
        if kind is not None:
            run.feed(kind, msg, owned=owned, log_time=m.log_time)
        if to_states:
            if kind == PAYLOAD:
                states.feed_payload(msg, owned=owned)
            else:
                states.feed_state(m.topic, msg, owned=owned)
    if "ledyn_ros" in stream.metadata:
        run.set_metadata(stream.metadata["ledyn_ros"])
    run.finish()
    if states is not None:
        states.finish()


_UNSET = object()


def _payload_context(stream: ChunkStream, f, task: Task, run, states) -> None:
    """Give each analysis the payload in effect before the task's warm-up: the last payload it
    takes (each analysis decides, by its own rules, e.g. a refused mass or frame changes nothing)
    from the newest chunk before the warm-up that holds one it takes, fed as context."""
    pay_topics = {ch.topic for ch in task.summary.channels.values() if topic_kind(ch.topic) == PAYLOAD}
    feeds = [(run, lambda msg: run.feed(PAYLOAD, msg, owned=False))]
    if states is not None and not states.fixed_payload:
        feeds.append((states, lambda msg: states.feed_payload(msg, owned=False)))
    for span in task.payload_spans:              # newest first
        if not feeds:
            break
        msgs = []
        for _, _, m in stream.messages(f, [span], (), topics=pay_topics):
            try:
                msgs.append(stream.decode(m))
            except Exception:  # noqa: BLE001 - undecodable: not a payload anyone takes
                continue
        for analysis, feed in list(feeds):
            before, analysis.payload = analysis.payload, _UNSET
            for msg in msgs:
                feed(msg)
            if analysis.payload is _UNSET:
                analysis.payload = before
            else:
                feeds.remove((analysis, feed))
    stream.metadata.clear()          # the reads above saw metadata beyond the warm-up's start


# ----------------------------------------------------------------------------------------------
# Running all tasks
# ----------------------------------------------------------------------------------------------

def run_tasks(tasks: list[Task], options: Options, workers: int | None = None,
              scheduler: str | None = None, progress: Callable[[int], None] | None = None,
              connect_timeout: float = CONNECT_TIMEOUT) -> Iterator[TaskResult]:
    """The results of ``tasks``: in order in this process (neither ``workers`` nor ``scheduler``),
    else through Dask as they complete. ``progress(bytes)`` is told the bytes done so far.
    Raises FleetError when the cluster cannot be reached or a task failed for good."""
    if workers is None and scheduler is None:
        done = 0
        for t in tasks:
            tick = (lambda b, base=done: progress(base + b)) if progress is not None else None
            r = run_task(t, options, progress=tick)
            done += t.owned_bytes
            if progress is not None:
                progress(done)
            yield r
        return
    yield from _run_dask(tasks, options, workers, scheduler, progress, connect_timeout)


def _run_dask(tasks, options, workers, scheduler, progress, connect_timeout) -> Iterator[TaskResult]:
    import dask
    from distributed import Client, as_completed
    cluster = None
    with dask.config.set({"distributed.comm.timeouts.connect": f"{connect_timeout}s"}):
        try:
            if scheduler is not None:
                client = Client(scheduler, timeout=connect_timeout)
            else:
                cluster = local_cluster(workers)
                client = Client(cluster, timeout=connect_timeout)
        except (OSError, TimeoutError) as exc:
            if cluster is not None:
                cluster.close()
            where = f"--scheduler {scheduler}" if scheduler else "the local cluster"
            raise FleetError(f"{where}: cannot connect within {connect_timeout:g} s: {exc}") from None
        except ValueError as exc:             # distributed's parse of the address
            raise FleetError(f"--scheduler {scheduler}: not a scheduler address: {exc}") from None
    try:
        futures = client.map(run_task, tasks, options=options, pure=False, retries=TASK_RETRIES,
                             key=[f"ledyn-task-{k}-{t.order[0]}-{t.order[1]}" for k, t in enumerate(tasks)])
        done = 0
        for fut in as_completed(futures):
            try:
                r = fut.result()
            except Exception as exc:  # noqa: BLE001 - KilledWorker and the like: name it, stop
                raise FleetError(f"a task failed on the cluster: {type(exc).__name__}: {exc}") from None
            fut.release()
            done += r.owned_bytes
            if progress is not None:
                progress(done)
            yield r
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def merged(results: Iterable[TaskResult]) -> dict[int, TaskResult]:
    """Bag index -> the merge of its tasks' results (any order in, the same out); a bag with a
    failed task keeps the first error by order."""
    out: dict[int, TaskResult] = {}
    for r in results:
        cur = out.get(r.index)
        if cur is None:
            out[r.index] = r
        elif cur.error or r.error:
            out[r.index] = min((x for x in (cur, r) if x.error), key=lambda x: x.order)
        else:
            out[r.index] = TaskResult(min(cur.order, r.order), cur.report.merge(r.report),
                                      cur.run.merge(r.run),
                                      cur.states.merge(r.states) if cur.states is not None else None,
                                      owned_bytes=cur.owned_bytes + r.owned_bytes)
    return out
