"""Identification data from bags: the normal equations WᵀW, Wᵀy per joint, streamed and mergeable.

    from ledyn_ros.identify.data import Settings, accumulate
    sums = accumulate(["bags/run1", "s3://lab/run2"], reg, Settings(topic="/joint_states"))
    G, b, c, rows = sums.arrays()     # per joint j: Σ Y_jᵀY_j (n, p, p), Σ Y_jᵀτ_j (n, p), Σ τ_j² (n,), rows (n,)

**Samples.** Every ``sensor_msgs/JointState`` on ``Settings.topic`` of any bag the project reads
(``bags.sources.open_bag``: rosbag2 MCAP and SQLite3, ROS 1, the node's own recordings, local or
object storage through ``bags.locations``). Joints are matched by name; joints the model does not
have are ignored. A message lacking one of the model's joints, without effort, with non-finite
numbers, or whose stamp does not increase is skipped and counted under its reason
(``Sums.skipped``); its stamp is the header's (the log time where the header has none). The bag
is read in batches (an MCAP chunk, or 4096 SQLite3 messages) and the JointStates of one CDR layout
are decoded at once (``bags.joint_states``); the others one by one, as rosbags decodes them.

**Derivatives.** Offline the future is known, so q̇ and q̈ come from a zero-phase (non-causal)
estimate: at each kept sample k, a polynomial of degree ``Settings.degree`` (3) is fitted by least
squares to the ``Settings.window`` samples centred on k, on their actual stamps (jitter and
dropped messages are no error; a window with a step over ``max_gap`` is not used), and q, q̇, q̈
are its value and derivatives at t_k; the effort is the same fit's value at t_k (the same
symmetric filter on both sides of the equation: "parallel filtering", so the filter's small
attenuation does not bias the fit, and torque noise is averaged over the window). This is the
local-polynomial (Savitzky–Golay) estimate of ``analysis/acceleration.py`` at a higher degree,
evaluated only at the kept samples. **Decimation**: one sample is kept per ``1/rate`` s slot of
the stamp (``Settings.rate``, 100 Hz by default), the first sample in its slot.

**Coulomb friction** changes sign with q̇; near a velocity reversal sign(q̇) of an estimated q̇ is
unreliable and stiction is not Coulomb friction. So joint j's row of a sample with |q̇_j| below
``Settings.reversal`` (0.02 rad/s) is left out of joint j's equations (counted in ``near_reversal``);
the other joints' rows of that sample stay.

**Sums.** Per joint j: Σ Y_jᵀY_j, Σ Y_jᵀτ_j, Σ τ_j², the row count, over the kept rows, where Y_j
is row j of the regressor (``regressor.Regressor``) — O(n·p²) memory whatever the bag's length;
weighting per joint (``estimate.py``) needs them per joint. Each block of ``BLOCK`` kept samples
gives float sums (``Sums.add_block``) that are added into ``mergeable.ExactSums``: merging the
results of bags or tasks is exact and independent of their order, and so the same on any number
of workers. The fit and the blocks are streamed as the bag is read (``_Fit``): memory is bounded
whatever the bag's length, and the blocks are those of one pass over the whole read.

**Dask.** ``accumulate(..., workers=N)`` (or ``scheduler=``) runs the tasks on a cluster as
``analysis/fleet.py`` does, with its planner: a task per bag, or per range of MCAP chunks of a
large finished bag (``target_bytes``) with chunks before and after as context, so that every
owned sample has its whole window. The tasks are the same whoever runs them; a split bag's sums
differ from its unsplit read by the rounding of the blocks' partial sums only (its blocks end at
the tasks' boundaries).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..analysis.mergeable import ExactSums, exact_ratio

JOINT_STATE_TYPE = "sensor_msgs/msg/JointState"
BLOCK = 2048                 # kept samples per block of float sums
PRODUCT_ROWS = 48            # rows per matrix product within a block (see Sums.add_block)
REASONS = ("missing_joints", "no_effort", "not_finite", "stamp_not_increasing", "undecodable")


class IdentifyError(ValueError):
    """Data that cannot identify the model; the message says what is missing or wrong."""


@dataclass(frozen=True)
class Settings:
    """How samples are taken from a bag (plain values: a Dask task carries them)."""
    topic: str = "/joint_states"
    rate: float = 100.0          # Hz: one kept sample per slot of 1/rate s
    window: int = 31             # samples of the local polynomial fit (odd)
    degree: int = 3
    max_gap: float = 0.05        # s: a window with a longer step is not used
    reversal: float = 0.02       # rad/s (m/s): |q̇| below this leaves the joint's row out

    def check(self) -> None:
        if not (np.isfinite(self.rate) and self.rate > 0):
            raise IdentifyError(f"rate must be > 0 Hz, got {self.rate}")
        if self.window < self.degree + 2 or self.window % 2 == 0:
            raise IdentifyError(f"window must be odd and at least degree + 2 = {self.degree + 2}, got {self.window}")
        if self.degree < 2:
            raise IdentifyError(f"degree must be >= 2 (q̈ is its second derivative), got {self.degree}")
        if not (self.max_gap > 0 and self.reversal >= 0):
            raise IdentifyError("max_gap must be > 0 and reversal >= 0")


@dataclass
class Sums:
    """The mergeable result of some samples (see the module docstring)."""
    n: int
    p: int
    G: ExactSums = None
    b: ExactSums = None
    c: ExactSums = None
    rows: list = None
    samples: int = 0                  # kept samples (decimated, with a whole window)
    messages: int = 0                 # JointState messages read
    skipped: dict = field(default_factory=dict)
    near_reversal: list = None        # rows left out per joint
    no_window: int = 0                # decimated samples without a whole gap-free window
    q_min: np.ndarray = None
    q_max: np.ndarray = None
    qd_max: np.ndarray = None
    qdd_max: np.ndarray = None
    sources: list = field(default_factory=list)    # the bags, with their read reports' summaries
    has_effort: bool = False
    seen_joints: set = field(default_factory=set)

    def __post_init__(self):
        n, p = self.n, self.p
        self.G = self.G or ExactSums(n * p * p)
        self.b = self.b or ExactSums(n * p)
        self.c = self.c or ExactSums(n)
        self.rows = self.rows or [0] * n
        self.near_reversal = self.near_reversal or [0] * n
        self.q_min = np.full(n, np.inf) if self.q_min is None else self.q_min
        self.q_max = np.full(n, -np.inf) if self.q_max is None else self.q_max
        self.qd_max = np.zeros(n) if self.qd_max is None else self.qd_max
        self.qdd_max = np.zeros(n) if self.qdd_max is None else self.qdd_max

    def merged(self, o: "Sums") -> "Sums":
        if (self.n, self.p) != (o.n, o.p):
            raise ValueError("sums of different regressors")
        skipped = dict(self.skipped)
        for k, v in o.skipped.items():
            skipped[k] = skipped.get(k, 0) + v
        return Sums(self.n, self.p, self.G.merged(o.G), self.b.merged(o.b), self.c.merged(o.c),
                    [a + b for a, b in zip(self.rows, o.rows)], self.samples + o.samples,
                    self.messages + o.messages, skipped,
                    [a + b for a, b in zip(self.near_reversal, o.near_reversal)], self.no_window + o.no_window,
                    np.minimum(self.q_min, o.q_min), np.maximum(self.q_max, o.q_max),
                    np.maximum(self.qd_max, o.qd_max), np.maximum(self.qdd_max, o.qdd_max),
                    self.sources + o.sources, self.has_effort or o.has_effort, self.seen_joints | o.seen_joints)

    def arrays(self):
        """(G (n, p, p), b (n, p), c (n,), rows (n,)) as floats (each correctly rounded)."""
        n, p = self.n, self.p
        G = np.array([exact_ratio(v, 1) for v in self.G.values()]).reshape(n, p, p)
        b = np.array([exact_ratio(v, 1) for v in self.b.values()]).reshape(n, p)
        c = np.array([exact_ratio(v, 1) for v in self.c.values()])
        return G, b, c, np.array(self.rows)

    def add_block(self, Y, tau, mask) -> None:
        """Add kept samples: Y (B, n, p), τ (B, n), mask (B, n) of the rows taken.

        Per joint j the block's Σ Y_jᵀY_j and Σ Y_jᵀτ_j are matrix products of PRODUCT_ROWS rows
        each (BLAS, one thread: products this small stay under OpenBLAS's threading threshold, and
        threads only slow a shared machine down), their results summed in order; every float sum
        of the block is within γ_B·Σ|terms| of the exact one, as any order of summing its B terms
        is (``test/test_identify_bulk.py`` bounds it against the plain per-term sum)."""
        B, n, p = Y.shape
        k = PRODUCT_ROWS
        parts = -(-B // k)
        Ym = np.zeros((n, parts * k, p))
        Ym[:, :B] = (Y * mask[:, :, None]).transpose(1, 0, 2)
        tm = tau * mask
        tt = np.zeros((n, parts * k, 1))
        tt[:, :B, 0] = tm.T
        Yr = Ym.reshape(n, parts, k, p)
        YrT = Yr.transpose(0, 1, 3, 2)
        self.G.add(np.matmul(YrT, Yr).sum(axis=1).reshape(1, -1))
        self.b.add(np.matmul(YrT, tt.reshape(n, parts, k, 1)).sum(axis=1).reshape(1, -1))
        self.c.add((tm * tm).sum(axis=0)[None, :])
        self.rows = [a + int(b) for a, b in zip(self.rows, mask.sum(axis=0))]


# ---- one stream of samples -------------------------------------------------------------------

def stamps_ns(sec, nanosec, log_time) -> np.ndarray:
    """int64 ns: the header stamp, or the log time where the header's is zero (both arrays)."""
    sec = np.asarray(sec, dtype=np.int64)
    nanosec = np.asarray(nanosec, dtype=np.int64)
    log = np.asarray(log_time, dtype=np.uint64).view(np.int64)
    return np.where((sec != 0) | (nanosec != 0), sec * 1_000_000_000 + nanosec, log)


class _Samples:
    """JointState messages -> rows (stamp, q, τ, owned) in the model's joint order, checked and
    counted, in bag order.

    ``add_batch`` takes a ``RawBatch`` of the bag: its JointStates are decoded in bulk
    (``bags.joint_states``: messages of one CDR layout at once) where the bag's definition allows,
    the others one by one by the stream's decoder. Each layout (one joint name list) is matched by
    name, checked and counted on arrays by ``_add``; ``take`` hands on the rows that pass, in bag
    order, with the stamps' rule applied across batches."""

    def __init__(self, names, sums: Sums):
        self.names = list(names)
        self.sums = sums
        self._index: dict = {}
        self._pieces: list = []       # (seq, t, q, τ, owned) of rows that pass, per layout
        self._t_max = np.iinfo(np.int64).min

    def _skip(self, reason, owned_mask) -> None:
        k = int(np.sum(owned_mask))
        if k:
            self.sums.skipped[reason] = self.sums.skipped.get(reason, 0) + k

    def _columns(self, key: tuple):
        """The model joints' columns in a message of names ``key`` (None: one is missing)."""
        if key not in self._index:
            pos = {nm: i for i, nm in enumerate(key)}
            idx = np.array([pos.get(nm, -1) for nm in self.names], dtype=np.intp)
            self._index[key] = None if np.any(idx < 0) else idx
        return self._index[key]

    def add_batch(self, batch, owned: bool, stream, seq0: int) -> None:
        """The JointStates of ``batch`` (messages ``seq0 + i`` of this read)."""
        from ..bags.joint_states import decode_batch
        chans = [c for c, (_, type_name) in batch.topics.items() if type_name == JOINT_STATE_TYPE]
        if not chans or not len(batch):
            return
        js = np.arange(len(batch)) if len(chans) == len(batch.topics) else \
            np.flatnonzero(np.isin(batch.channel_id, chans))
        rest = js
        if batch.encoding == "cdr" and stream.bulk_decodable(batch.message(int(js[0]))):
            groups, left = decode_batch(batch.data, batch.offset[js], batch.length[js])
            for g in groups:
                rows = js[g.index]
                self._add(seq0 + rows, g.names, stamps_ns(g.sec, g.nanosec, batch.log_time[rows]),
                          g.position, g.effort, owned)
            rest = js[left]
        for i in rest.tolist():
            try:
                msg = stream.decode(batch.message(i))
            except Exception:  # noqa: BLE001 - an undecodable message is counted, not fatal
                if owned:
                    self.sums.skipped["undecodable"] = self.sums.skipped.get("undecodable", 0) + 1
                continue
            st = msg.header.stamp
            self._add(np.array([seq0 + i]), tuple(msg.name), stamps_ns([st.sec], [st.nanosec], batch.log_time[i:i + 1]),
                      np.asarray(msg.position, dtype=float)[None, :], np.asarray(msg.effort, dtype=float)[None, :],
                      owned)

    def _add(self, seq, names, t, P, E, owned: bool) -> None:
        """Messages of one name list: matched, checked (each failure counted under its reason)."""
        s = self.sums
        k = len(seq)
        own = np.full(k, owned)
        key = tuple(names)
        if owned:
            s.messages += k
            s.seen_joints |= set(key)
            s.has_effort = s.has_effort or E.shape[1] > 0
        idx = self._columns(key)
        if idx is None:
            self._skip("missing_joints", own)
            return
        width = len(key)
        if E.shape[1] != width:
            self._skip("no_effort", own)
            return
        if P.shape[1] != width:
            self._skip("missing_joints", own)
            return
        P, E = P[:, idx], E[:, idx]
        fin = np.all(np.isfinite(P), axis=1) & np.all(np.isfinite(E), axis=1)
        self._skip("not_finite", own & ~fin)
        if np.all(fin):
            self._pieces.append((seq, t, P, E, own))
        elif np.any(fin):
            self._pieces.append((seq[fin], t[fin], P[fin], E[fin], own[fin]))

    def take(self):
        """(t (N,), q (N, n), τ (N, n), owned (N,)) of the rows added since the last call that
        pass, in bag order: a message whose stamp is not after every earlier one's is dropped."""
        n = len(self.names)
        if not self._pieces:
            return np.zeros(0, np.int64), np.zeros((0, n)), np.zeros((0, n)), np.zeros(0, bool)
        if len(self._pieces) == 1:
            seq, t, q, tau, owned = self._pieces[0]
        else:
            seq, t, q, tau, owned = (np.concatenate(a) for a in zip(*self._pieces))
            order = np.argsort(seq, kind="stable")
            t, q, tau, owned = t[order], q[order], tau[order], owned[order]
        self._pieces = []
        prev = np.maximum.accumulate(np.concatenate(([self._t_max], t[:-1])))
        inc = t > prev
        self._t_max = max(self._t_max, int(t.max()))
        self._skip("stamp_not_increasing", owned[~inc])
        return t[inc], q[inc], tau[inc], owned[inc]


class _Fit:
    """Rows (in bag order) -> the fit, the decimation, the regressor and the sums, streamed.

    The kept samples ("centres": the first owned row of each 1/rate slot) go in blocks of BLOCK
    from the first, as in one pass over the whole read; a block is done as soon as the rows its
    windows need are in, and rows no window needs any more are dropped, so memory stays bounded
    whatever the bag's length. The blocks, their rows and so the float sums are those of one pass
    over the whole read, bit for bit."""

    def __init__(self, reg, settings: Settings, sums: Sums):
        self.reg, self.settings, self.sums = reg, settings, sums
        n = reg.model.n
        self.t = np.zeros(0, np.int64)
        self.x = np.zeros((0, 2 * n))
        self.base = 0                         # index in the read of the buffer's first row
        self.centres = np.zeros(0, np.int64)  # pending, as indices in the read
        self.last_slot = None
        self.period = int(round(1e9 / settings.rate))
        self.h = settings.window // 2

    def push(self, t, q, tau, owned) -> None:
        if len(t) == 0:
            return
        slot = t // self.period
        first = np.ones(len(t), dtype=bool)
        first[1:] = slot[1:] != slot[:-1]
        if self.last_slot is not None:
            first[0] = slot[0] != self.last_slot
        self.last_slot = int(slot[-1])
        start = self.base + len(self.t)
        self.centres = np.concatenate((self.centres, start + np.flatnonzero(first & owned)))
        self.t = np.concatenate((self.t, t))
        self.x = np.concatenate((self.x, np.concatenate((q, tau), axis=1)))
        self._drain(final=False)

    def finish(self) -> None:
        self._drain(final=True)

    def _drain(self, final: bool) -> None:
        end = self.base + len(self.t)
        while self.centres.size:
            if self.centres.size >= BLOCK and self.centres[BLOCK - 1] + self.h < end:
                block = self.centres[:BLOCK]
            elif final:
                block = self.centres[:BLOCK]
            else:
                break
            self.centres = self.centres[len(block):]
            self._block(block - self.base)
        keep = (int(self.centres[0]) if self.centres.size else end) - self.h
        if keep > self.base:
            cut = keep - self.base
            self.t, self.x, self.base = self.t[cut:], self.x[cut:], keep

    def _block(self, cen) -> None:
        s, settings, reg = self.sums, self.settings, self.reg
        n = reg.model.n
        ok, c0, c1, c2 = local_fit(self.t, self.x, cen, settings.window, settings.degree, int(settings.max_gap * 1e9))
        s.no_window += int(np.sum(~ok))
        if not np.any(ok):
            return
        qf, qdf, qddf, tf = c0[ok, :n], c1[ok, :n], c2[ok, :n], c0[ok, n:]
        mask = np.ones(qf.shape)
        if "coulomb" in reg.friction:
            slow = np.abs(qdf) < settings.reversal
            mask[slow] = 0.0
            s.near_reversal = [a + int(b) for a, b in zip(s.near_reversal, slow.sum(axis=0))]
        Y = reg.matrix(qf, qdf, qddf)
        s.add_block(Y, tf, mask)
        s.samples += int(ok.sum())
        s.q_min = np.minimum(s.q_min, qf.min(axis=0))
        s.q_max = np.maximum(s.q_max, qf.max(axis=0))
        s.qd_max = np.maximum(s.qd_max, np.abs(qdf).max(axis=0))
        s.qdd_max = np.maximum(s.qdd_max, np.abs(qddf).max(axis=0))


def local_fit(t_ns, x, centres, window: int, degree: int, max_gap_ns: int):
    """Value, first and second derivative at t[centres] of the degree-``degree`` least-squares
    polynomial through the ``window`` samples centred on each (on their stamps). ``x`` (N, m).
    Returns (valid (M,), c0, c1, c2) with c (M, m); invalid centres (window off the ends or with
    a step over max_gap) have undefined rows."""
    N = len(t_ns)
    h = window // 2
    ok = (centres >= h) & (centres < N - h)
    cc = np.where(ok, centres, h)
    offsets = np.arange(-h, h + 1)
    idx = cc[:, None] + offsets[None, :]
    idx = np.clip(idx, 0, N - 1)
    tw = t_ns[idx]
    steps = np.diff(tw, axis=1)
    ok &= np.all(steps <= max_gap_ns, axis=1) & np.all(steps > 0, axis=1)
    tau = (tw - t_ns[cc][:, None]) * 1e-9
    scale = np.maximum(np.abs(tau).max(axis=1), 1e-12)
    s = tau / scale[:, None]
    V = s[:, :, None] ** np.arange(degree + 1)[None, None, :]            # (M, W, d+1)
    A = np.einsum("mwi,mwj->mij", V, V)
    A[~ok] = np.eye(degree + 1)
    rhs = np.einsum("mwi,mwk->mik", V, x[idx])
    coef = np.linalg.solve(A, rhs)                                      # (M, d+1, m)
    return ok, coef[:, 0], coef[:, 1] / scale[:, None], 2.0 * coef[:, 2] / (scale * scale)[:, None]


# ---- tasks -------------------------------------------------------------------------------------

@dataclass(frozen=True)
class Job:
    """What a worker needs besides the task: the model source and the regressor's options."""
    model: str
    root: str | None
    tip: str | None
    friction: tuple
    settings: Settings
    joint_names: tuple | None = None   # the bag's names of the model's coordinates (None: the model's)


def regressor_of(job: Job):
    from .model_io import load_for_identification
    from .regressor import Regressor
    model, _ = load_for_identification(job.model, job.root, job.tip)
    return Regressor(model, friction=job.friction)


_REG_CACHE: dict = {}


def _cached_regressor(job: Job):
    key = (job.model, job.root, job.tip, job.friction)
    reg = _REG_CACHE.get(key)
    if reg is None:
        reg = _REG_CACHE[key] = regressor_of(job)
    return reg


def run_task(task, job: Job, reg=None) -> tuple:
    """(order, Sums or None, error or None) of one fleet task (a whole bag or a chunk range)."""
    from ..bags.reader import BagError, ChunkStream
    from ..bags.sources import open_bag
    from ..analysis import fleet
    reg = reg if reg is not None else _cached_regressor(job)
    sums = Sums(reg.model.n, reg.p)
    samples = _Samples(job.joint_names or reg.model.joint_names, sums)
    fit = _Fit(reg, job.settings, sums)
    topic = job.settings.topic
    label = fleet.bag_label(task.bag)
    try:
        f = None
        if task.owned is None:
            stream = open_bag(task.bag)
            batches = ((True, b) for b in stream.batches(topics={topic}))
        else:
            stream = ChunkStream(fleet._report_path(task.bag), task.summary)
            f = fleet.open_file(task.bag)
            first, stop = task.owned
            batches = ((own, b) for _, own, b in stream.batches(f, task.spans, range(first, stop), topics={topic}))
        try:
            seq = 0
            for owned, batch in batches:
                samples.add_batch(batch, owned, stream, seq)
                seq += len(batch)
                fit.push(*samples.take())
        finally:
            if f is not None:
                f.close()
        rep = stream.report
        if getattr(rep, "error", None):
            sums.skipped["read_error"] = sums.skipped.get("read_error", 0) + 1
        fit.finish()
        sums.sources.append((task.order, label, getattr(rep, "error", None)))
        return task.order, sums, None
    except BagError as exc:
        return task.order, None, str(exc)
    except OSError as exc:
        return task.order, None, f"{label}: {exc}"


def accumulate(bags, reg, job: Job, workers: int | None = None, scheduler: str | None = None,
               target_bytes: int | None = None) -> Sums:
    """The merged sums of ``bags`` (paths or ``locations.BagRef``), in this process or on Dask
    (``workers``: a local cluster; ``scheduler``: an existing one). Raises IdentifyError naming a
    bag that cannot be read. On Dask, an MCAP bag larger than ``target_bytes`` (None: fleet's
    TARGET_BYTES, 64 MiB) is split into tasks of ranges of its chunks; in this process, a bag is
    one task unless ``target_bytes`` is given."""
    from ..analysis import fleet
    from ..bags.reader import BagError
    job.settings.check()
    if target_bytes is None and (workers is not None or scheduler is not None):
        target_bytes = fleet.TARGET_BYTES
    opts = fleet.Options(model="identify", joint_states_topics=(job.settings.topic,))
    errors: dict = {}
    try:
        tasks = fleet.plan(list(bags), target_bytes=target_bytes, warmup=job.settings.window,
                           tail=job.settings.window, options=opts, errors=errors)
    except BagError as exc:
        raise IdentifyError(str(exc)) from None
    if errors:
        raise IdentifyError("; ".join(errors[k] for k in sorted(errors)))
    results = []
    if workers is None and scheduler is None:
        results = [run_task(t, job, reg) for t in tasks]
    else:
        results = _run_dask(tasks, job, workers, scheduler)
    total = Sums(reg.model.n, reg.p)
    for order, sums, err in sorted(results, key=lambda r: r[0]):
        if err is not None:
            raise IdentifyError(err)
        total = total.merged(sums)
    total.sources = sorted(total.sources)
    total.skipped = dict(sorted(total.skipped.items()))
    return total


def _run_dask(tasks, job, workers, scheduler) -> list:
    from distributed import Client
    from ..analysis import fleet
    cluster = None
    try:
        if scheduler is not None:
            client = Client(scheduler, timeout=fleet.CONNECT_TIMEOUT)
        else:
            cluster = fleet.local_cluster(workers)
            client = Client(cluster, timeout=fleet.CONNECT_TIMEOUT)
    except (OSError, TimeoutError, ValueError) as exc:
        if cluster is not None:
            cluster.close()
        raise IdentifyError(f"cannot reach the Dask cluster: {exc}") from None
    try:
        futures = client.map(run_task, tasks, job=job, pure=False, retries=fleet.TASK_RETRIES)
        try:
            return client.gather(futures)
        except Exception as exc:  # noqa: BLE001 - a task that failed for good: name it
            raise IdentifyError(f"a task failed on the cluster: {type(exc).__name__}: {exc}") from None
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def check_data(sums: Sums, names, bags, topic: str) -> None:
    """Refuse data that cannot identify anything, with what is missing (``names``: the joint
    names looked for in the bags)."""
    shown = ", ".join(str(b) for b in bags)
    if sums.messages == 0:
        raise IdentifyError(f"{shown}: no sensor_msgs/JointState on topic {topic}; "
                            "give the topic the arm's joint states are on (--topic)")
    missing = [nm for nm in names if nm not in sums.seen_joints]
    if missing:
        raise IdentifyError(f"{shown}: the model's joints {missing} are in no JointState of the bag "
                            f"(it has {sorted(sums.seen_joints)}); give --joint-names or the right --model/--tip")
    if not sums.has_effort:
        raise IdentifyError(f"{shown}: the joint states carry no effort: identification needs the measured "
                            "joint torques (JointState.effort) with the motion")
    if sums.samples == 0:
        raise IdentifyError(f"{shown}: no usable sample (skipped: {sums.skipped}, without a whole window: "
                            f"{sums.no_window})")

