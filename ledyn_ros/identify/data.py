"""Identification data from bags: the normal equations WᵀW, Wᵀy per joint, streamed and mergeable.

    from ledyn_ros.identify.data import Settings, accumulate
    sums = accumulate(["bags/run1", "s3://lab/run2"], reg, Settings(topic="/joint_states"))
    G, b, c, rows = sums.arrays()     # per joint j: Σ Y_jᵀY_j (n, p, p), Σ Y_jᵀτ_j (n, p), Σ τ_j² (n,), rows (n,)

**Samples.** Every ``sensor_msgs/JointState`` on ``Settings.topic`` of any bag the project reads
(``bags.sources.open_bag``: rosbag2 MCAP and SQLite3, ROS 1, the node's own recordings, local or
object storage through ``bags.locations``). Joints are matched by name; joints the model does not
have are ignored. A message lacking one of the model's joints, without effort, with non-finite
numbers, or whose stamp does not increase is skipped and counted under its reason
(``Sums.skipped``); its stamp is the header's (the log time where the header has none).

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
gives float sums that are added into ``mergeable.ExactSums``: merging the results of bags or
tasks is exact and independent of their order, and so the same on any number of workers.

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
        """Add kept samples: Y (B, n, p), τ (B, n), mask (B, n) of the rows taken."""
        Ym = Y * mask[:, :, None]
        tm = tau * mask
        self.G.add(np.einsum("bjp,bjq->jpq", Ym, Ym).reshape(1, -1))
        self.b.add(np.einsum("bjp,bj->jp", Ym, tm).reshape(1, -1))
        self.c.add((tm * tm).sum(axis=0)[None, :])
        self.rows = [a + int(b) for a, b in zip(self.rows, mask.sum(axis=0))]


# ---- one stream of samples -------------------------------------------------------------------

class _Samples:
    """JointState messages -> arrays of (stamp, q, τ, owned) in the model's joint order.

    ``feed`` only keeps what each message holds (a message costs a few µs here beyond its
    decoding); the matching by name, the checks and the counting are done per group of messages
    with the same joint names, on arrays, by ``arrays``."""

    def __init__(self, names, sums: Sums):
        self.names = list(names)
        self.sums = sums
        self._keys: dict = {}
        self.rows: list = []          # (key id, stamp, position, effort, owned)

    def feed(self, msg, log_time: int, owned: bool) -> None:
        s = self.sums
        if owned:
            s.messages += 1
        key = tuple(msg.name)
        kid = self._keys.get(key)
        if kid is None:
            kid = self._keys[key] = len(self._keys)
        if owned:
            s.seen_joints |= set(key)
        st = msg.header.stamp
        t = st.sec * 1_000_000_000 + st.nanosec if (st.sec or st.nanosec) else int(log_time)
        self.rows.append((kid, t, msg.position, msg.effort, owned))

    def _skip(self, reason, owned_mask) -> None:
        k = int(np.sum(owned_mask))
        if k:
            self.sums.skipped[reason] = self.sums.skipped.get(reason, 0) + k

    def arrays(self):
        """(t (N,), q (N, n), τ (N, n), owned (N,)) of the messages that pass, in their order."""
        s = self.sums
        n = len(self.names)
        if not self.rows:
            return np.zeros(0, np.int64), np.zeros((0, n)), np.zeros((0, n)), np.zeros(0, bool)
        kid = np.array([r[0] for r in self.rows])
        t = np.array([r[1] for r in self.rows], dtype=np.int64)
        owned = np.array([r[4] for r in self.rows], dtype=bool)
        q = np.full((len(self.rows), n), np.nan)
        tau = np.full((len(self.rows), n), np.nan)
        good = np.zeros(len(self.rows), dtype=bool)
        if any(r[4] for r in self.rows):
            s.has_effort = s.has_effort or any(len(r[3]) > 0 for r in self.rows if r[4])
        for key, k in self._keys.items():
            rows = np.flatnonzero(kid == k)
            pos = {nm: i for i, nm in enumerate(key)}
            idx = np.array([pos.get(nm, -1) for nm in self.names])
            if np.any(idx < 0):
                self._skip("missing_joints", owned[rows])
                continue
            width = len(key)
            lens_e = np.array([len(self.rows[i][3]) for i in rows])
            lens_q = np.array([len(self.rows[i][2]) for i in rows])
            no_eff = lens_e != width
            self._skip("no_effort", owned[rows] & no_eff)
            bad_q = ~no_eff & (lens_q != width)
            self._skip("missing_joints", owned[rows] & bad_q)
            ok_rows = rows[~no_eff & ~bad_q]
            if ok_rows.size == 0:
                continue
            P = np.stack([np.asarray(self.rows[i][2], dtype=float) for i in ok_rows])[:, idx]
            E = np.stack([np.asarray(self.rows[i][3], dtype=float) for i in ok_rows])[:, idx]
            fin = np.all(np.isfinite(P), axis=1) & np.all(np.isfinite(E), axis=1)
            self._skip("not_finite", owned[ok_rows] & ~fin)
            q[ok_rows[fin]], tau[ok_rows[fin]] = P[fin], E[fin]
            good[ok_rows[fin]] = True
        # stamps must increase: a message not after every earlier one is dropped (as one by one)
        tg = t[good]
        prev = np.maximum.accumulate(np.concatenate(([np.iinfo(np.int64).min], tg[:-1])))
        inc = tg > prev
        gi = np.flatnonzero(good)
        self._skip("stamp_not_increasing", owned[gi[~inc]])
        keep = gi[inc]
        self.rows = []
        return t[keep], q[keep], tau[keep], owned[keep]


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


def _process(samples: _Samples, reg, settings: Settings) -> None:
    """Fit, decimate, build the regressor and add the owned kept samples to the sums."""
    s = samples.sums
    t, q, tau, owned = samples.arrays()
    if len(t) == 0:
        return
    period = int(round(1e9 / settings.rate))
    slot = t // period
    first = np.ones(len(t), dtype=bool)
    first[1:] = slot[1:] != slot[:-1]
    centres = np.flatnonzero(first & owned)
    if centres.size == 0:
        return
    n = reg.model.n
    for lo in range(0, len(centres), BLOCK):
        cen = centres[lo:lo + BLOCK]
        ok, c0, c1, c2 = local_fit(t, np.concatenate((q, tau), axis=1), cen, settings.window, settings.degree,
                                   int(settings.max_gap * 1e9))
        s.no_window += int(np.sum(~ok))
        if not np.any(ok):
            continue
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
    topic = job.settings.topic
    label = fleet.bag_label(task.bag)
    try:
        if task.owned is None:
            stream = open_bag(task.bag)
            topics = stream.topics() if hasattr(stream, "topics") else {}
            items = ((True, m) for m in stream.messages(topics={topic}))
        else:
            stream = ChunkStream(fleet._report_path(task.bag), task.summary)
            f = fleet.open_file(task.bag)
            first, stop = task.owned
            items = ((own, m) for _, own, m in stream.messages(f, task.spans, range(first, stop), topics={topic}))
        try:
            for owned, m in items:
                if m.type_name != JOINT_STATE_TYPE:
                    continue
                try:
                    msg = stream.decode(m)
                except Exception:  # noqa: BLE001 - an undecodable message is counted, not fatal
                    if owned:
                        sums.skipped["undecodable"] = sums.skipped.get("undecodable", 0) + 1
                    continue
                samples.feed(msg, m.log_time, owned)
        finally:
            if task.owned is not None:
                f.close()
        rep = stream.report
        if getattr(rep, "error", None):
            sums.skipped["read_error"] = sums.skipped.get("read_error", 0) + 1
        _process(samples, reg, job.settings)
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
    bag that cannot be read."""
    from ..analysis import fleet
    from ..bags.reader import BagError
    job.settings.check()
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

