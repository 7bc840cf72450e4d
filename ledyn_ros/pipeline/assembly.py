"""joint_states as robots publish them: one state from several messages, and q̇ from positions.

    asm = JointStateAssembler(model.joint_names, held_names=tree_only, max_skew_s=0.005)
    state = asm.add(t_ns, names, position, velocity)   # Assembled, None (nothing yet), or raises Rejected
    vel = VelocityEstimator(model.n, cutoff_hz, max_dt, continuous_joints(model))
    qd, how, pending = vel.estimate(state.t_ns, state.q, state.qd)   # how: GIVEN, ESTIMATED or FIRST
    vel.commit(pending)                                  # once the state is answered (or FIRST)

Plain values in, plain values out, no ROS (the node's Session and the offline analysis both call
this). ``names`` is a sequence of strings, ``position``/``velocity`` sequences of floats (numpy
arrays or lists; ``velocity`` may be empty: positions only).

Assembly (:class:`JointStateAssembler`), the rules:

* A message that names every model joint (extra joints ignored) is answered at once, with the
  checks and the reasons of the node before: a duplicated name (duplicate_joint), an empty position
  (empty_position), an array whose length differs from the names' (length_mismatch), NaN or inf in
  a model joint's value (non_finite). q and q̇ are bit for bit today's ``joint_state_lists``; an
  empty velocity is no longer refused (empty_velocity): it means positions only, q̇ "not given".
  The name list's matching is cached per name tuple, as ``JointMatcher`` does.
* A message that names some model joints is a part. Per model joint the latest position, velocity
  and stamp are kept. The answer comes when every model joint has been updated since the last
  answer and all those updates lie within ``max_skew`` of each other; it is stamped with the newest
  part's stamp. So parts under one stamp (a robot with separate drivers) give one answer, made by
  the part that completes the set, and parts a little apart (2 ms) too: no timer, no waiting
  beyond the last part. The latency cost of the rule is exactly that: an answer leaves with the
  last part of its state, never earlier (a state in one message: none).
* A part whose model joints all have that stamp already (a repeat) is refused as stamp_repeated,
  as a repeated full message is by the node's order check; nothing of it is taken.
* The parts of a state -- every message from the first after an answer to the one that completes
  it -- must lie within ``max_skew``. A part that arrives more than ``max_skew`` after (or before:
  a clock that went back) the first of the pending state gives that state up: ``add`` raises
  Rejected(stale_joint), naming the joints not updated in time, to be counted once for that state;
  the part itself is taken, and with the updates still within ``max_skew`` of it starts the next
  state. So a joint that goes stale means no answer, one stale_joint per state given up, never an
  answer built on an old position.
* Joints the model does not have are ignored; a message with no model joint gives None. Only
  while some model joint has never been named by any message, a message that names joints the
  model does not have (and no held joint) is refused as before, unknown_joint with the same detail:
  a wrong model or joint_names (a misspelt joint is never named) is said, and a robot's other
  publishers that have not started yet cost a few refusals at most. No names: missing_joint.
* A message with every model joint also gives up a pending state further than ``max_skew`` from
  it (``Assembled.stale``); one within it is completed by it.
* ``held_names`` (a chain cut from a tree, root/tip: the tree's joints off the chain): their live
  positions, from any message, are collected (latest per name, finite ones only) and handed with
  the next answer as ``Assembled.held``, (name, position) pairs for ``HeldChain.hold`` -- the node's
  ``PresentMatcher`` + ``HeldChain.hold`` step. A refused message hands none.

q̇ from positions (:class:`VelocityEstimator`): where a state's q̇ is not given, it is the slope
at the newest stamp of the parabola through the last three positions on their stamps (second
order, no lag; two positions at the second sample), continuous joints unwrapped, then the node's
first-order low-pass with the same cut-off as q̈ (``acceleration_cutoff_hz``): one parameter
governs both. q̈ then comes from the node's ``AccelerationEstimator`` on that q̇, as for a measured
one. Given velocities are used as given.

Offline (:func:`offline_states`): the same classes over a sequence of message values, with the
node's order check, yielding what the node would answer.

The node's Session, in place of its one-message joint step, in this order (``offline_states`` is
the same sequence without the clock-reset detection of the order check)::

    asm = JointStateAssembler(arm.names, arm.held.joint_names if arm.held else (), max_skew_s)
    vel = VelocityEstimator(n, acceleration_cutoff_hz, acceleration_max_dt, continuous_joints(bare))
    state = asm.add(t_ns or t_rx_ns, names, position, velocity)   # Rejected: refuse it (counted)
    if state is None: return None                                 # waiting for the other parts
    if state.stale: refuse(state.stale)                           # counted; this state is answered
    if arm.held: arm.dynamics.hold(state.held)                    # not arm.held.pairs(names)
    reset = order.check(state.t_ns, allow_repeat=False)           # (after check_future)
    qd, how, vpend = vel.estimate(state.t_ns, state.q, state.qd, restart=reset)   # or, cheaper when
    # state.velocity_given: state.qd, GIVEN, None (then vel.reset() once, at the first such state)
    if how == FIRST:                                              # taken, not answered
        vel.commit(vpend); order.accept(state.t_ns); return None
    qdd, estimated, apend = accel.estimate(state.t_ns, qd, restart=reset)
    ...                                                           # limits, torques, outputs
    on commit: accel.commit(apend); vel.commit(vpend); order.accept(state.t_ns)
    how == ESTIMATED: count velocity_estimated (an info line at the first)
    restart_timeline: asm.reset(); vel.reset()
"""
from __future__ import annotations

import math
from functools import partial
from typing import Iterable, Iterator, NamedTuple

from .joints import name_positions
from .reasons import Reason, Rejected

DEFAULT_MAX_SKEW_S = 0.005      # see JointStateAssembler
NAMES_SHOWN = 8                 # joint names listed in a stale_joint detail
TWO_PI = 2.0 * math.pi

GIVEN, ESTIMATED, FIRST = "given", "estimated", "first"     # VelocityEstimator.estimate's ``how``

_FULL, _PART, _NONE = 0, 1, 2


class Assembled(NamedTuple):
    """One state to answer. ``q``: n floats in model order; ``qd``: n entries in model order, a
    float or None where the velocity was not given; ``velocity_given``: every entry a float;
    ``held``: (name, position) pairs of held joints received since the last answer (latest per
    name); ``stale``: a :class:`Rejected` (stale_joint) for a state this message gave up while
    completing another (rare: only when it brings the joints that were missing), else None."""
    t_ns: int
    q: list
    qd: list
    velocity_given: bool
    held: tuple = ()
    stale: Rejected | None = None


_assembled = partial(tuple.__new__, Assembled)     # an Assembled from a tuple, no Python frame on the way


def continuous_joints(model) -> tuple:
    """Per model joint (``model.joint_names`` order) whether its angle may wrap: a revolute joint
    with no position limits, which is what a URDF ``continuous`` joint loads as
    (``urdf_model._limits``: a URDF revolute joint always has finite limits)."""
    by_name = {j.name: j for j in model.joints}
    out = []
    for nm in model.joint_names:
        j = by_name[nm]
        out.append(not j.prismatic and math.isinf(j.lower) and math.isinf(j.upper))
    return tuple(out)


def _names_text(names) -> str:
    names = list(names)
    shown = ", ".join(names[:NAMES_SHOWN])
    return shown + (f" and {len(names) - NAMES_SHOWN} more" if len(names) > NAMES_SHOWN else "")


def _floats(values, n_names: int, field: str) -> list:
    """All entries of one array field as floats, checked for length (not for finiteness)."""
    if len(values) != n_names:
        raise Rejected(Reason.LENGTH_MISMATCH, f"{field} has {len(values)} entries for {n_names} names")
    return values.tolist() if hasattr(values, "tolist") else [float(v) for v in values]


def _pick(values, idx: tuple, n_names: int, field: str) -> list:
    """The entries ``idx`` of one array field as floats, checked for length and finiteness (the
    same checks, in the same order and words, as ``ros.conversions._pick``)."""
    if len(values) == 0:
        raise Rejected(Reason.EMPTY_POSITION, f"{field} is empty")
    every = _floats(values, n_names, field)
    out = [every[i] for i in idx]
    if not all(map(math.isfinite, out)):
        raise Rejected(Reason.NON_FINITE, f"{field} contains NaN or inf")
    return out


class JointStateAssembler:
    """States of the joints ``joint_names`` (model order) from joint_states messages; see the
    module docstring for the rules.

    ``max_skew_s``: how far apart (s) the parts of one state may be. The default, 5 ms, is half
    the period of a 100 Hz publisher: two publishers at the same rate of 100 Hz or more, whatever
    their phase, always have parts within it of each other, and the position it lets a part lag is
    q̇·5 ms at most (5 mrad at 1 rad/s). ros2_control's joint_state_broadcaster stamps all joints
    alike (skew 0). ``held_names``: joints off the model whose positions are collected (see
    ``Assembled.held``). ``counts["ignored"]``: messages with no model joint after all were named.
    """
    CACHE_SIZE = 32

    def __init__(self, joint_names, held_names=(), max_skew_s: float = DEFAULT_MAX_SKEW_S):
        self.joint_names = tuple(joint_names)
        self.n = len(self.joint_names)
        if self.n == 0:
            raise ValueError("a JointStateAssembler needs at least one joint name")
        if len(set(self.joint_names)) != self.n:
            raise ValueError(f"joint names repeat: {list(self.joint_names)}")
        self._slot = {nm: j for j, nm in enumerate(self.joint_names)}
        self.held_names = tuple(nm for nm in held_names if nm not in self._slot)
        self._held_set = frozenset(self.held_names)
        self.max_skew_s = max_skew_s
        self._cache: dict[tuple, tuple] = {}
        self.counts = {"ignored": 0}
        self.reset()

    @property
    def max_skew_s(self) -> float:
        return self._skew_ns * 1e-9

    @max_skew_s.setter
    def max_skew_s(self, value: float):
        value = float(value)
        if not (math.isfinite(value) and value >= 0.0):
            raise ValueError(f"max_skew_s must be a finite number >= 0, got {value!r}")
        self._skew_ns = int(round(value * 1e9))

    def reset(self):
        """Forget every joint's value and the pending state (a new timeline: the node's clock reset)."""
        n = self.n
        self._q = [0.0] * n
        self._qd: list = [None] * n
        self._t: list = [None] * n                # latest stamp per joint; None: never received
        self._full_t = None                       # a full message answered since: every _t is this
        self._pending = [False] * n
        self._n_pending = 0
        self._lo = self._hi = 0                   # stamps of the pending parts (first and newest)
        self._held: dict = {}
        self._busy = False                        # _n_pending or _held: the full path must clear them
        self._named = [False] * n                 # each model joint named by a message (refused or not)
        self._all_named = False                   # all of them (also: _full_t set)

    # ---- matching -------------------------------------------------------------------------------
    def _layout(self, names) -> tuple:
        key = tuple(names)
        hit = self._cache.get(key)
        if hit is None:
            hit = self._match(key)
            if len(self._cache) >= self.CACHE_SIZE:
                self._cache.clear()
            self._cache[key] = hit
        return hit

    def _match(self, names: tuple) -> tuple:
        pos = name_positions(names)
        held = tuple((nm, i) for i, nm in enumerate(names) if nm in self._held_set)
        present = [(self._slot[nm], i) for i, nm in enumerate(names) if nm in self._slot]
        if len(present) == self.n:
            return _FULL, tuple(pos[nm] for nm in self.joint_names), held
        unknown = tuple(nm for nm in names if nm not in self._slot and nm not in self._held_set)
        if present:
            present.sort()
            return _PART, tuple(s for s, _ in present), tuple(i for _, i in present), held, unknown
        return _NONE, (), (), held, unknown

    # ---- one message ----------------------------------------------------------------------------
    def add(self, t_ns: int, names, position, velocity=()) -> Assembled | None:
        """One message's values; an :class:`Assembled` state to answer, None (nothing to answer
        yet), or raises :class:`Rejected`."""
        layout = self._cache.get(tuple(names))
        if layout is None:
            layout = self._layout(names)
        if layout[0] is not _FULL:
            return self._part(t_ns, layout, names, position, velocity)
        # every model joint: answered at once (the node's path before, as cheap: one cached index)
        idx = layout[1]
        n = len(names)
        if len(position) == 0:
            raise Rejected(Reason.EMPTY_POSITION, "position is empty")
        if len(position) != n:
            raise Rejected(Reason.LENGTH_MISMATCH, f"position has {len(position)} entries for {n} names")
        every = position.tolist() if hasattr(position, "tolist") else [float(v) for v in position]
        q = [every[i] for i in idx]
        if not all(map(math.isfinite, q)):
            raise Rejected(Reason.NON_FINITE, "position contains NaN or inf")
        if len(velocity):
            if len(velocity) != n:
                raise Rejected(Reason.LENGTH_MISMATCH, f"velocity has {len(velocity)} entries for {n} names")
            every_v = velocity.tolist() if hasattr(velocity, "tolist") else [float(v) for v in velocity]
            qd = [every_v[i] for i in idx]
            if not all(map(math.isfinite, qd)):
                raise Rejected(Reason.NON_FINITE, "velocity contains NaN or inf")
            given = True
        else:
            qd, given = [None] * self.n, False
        held = layout[2]
        if held:
            held = tuple((nm, every[i]) for nm, i in held if math.isfinite(every[i]))
        stale = None
        if self._busy:                    # parts pending, or held positions waiting for an answer
            if self._n_pending and max(self._hi, t_ns) - min(self._lo, t_ns) > self._skew_ns:
                stale = self._give_up(t_ns)
            held = self._flush_held(held)
            self._clear_pending()
        self._full_t = t_ns
        return _assembled((t_ns, q, qd, given, held, stale))

    def _held_pairs(self, held_idx, position, n) -> tuple:
        every = _floats(position, n, "position")
        return tuple((nm, every[i]) for nm, i in held_idx if math.isfinite(every[i]))

    def _flush_held(self, latest: tuple) -> tuple:
        pending = self._held
        if not pending:
            return latest
        pending.update(latest)
        out = tuple(pending.items())
        pending.clear()
        return out

    def _clear_pending(self):
        self._pending = [False] * self.n
        self._n_pending = 0
        self._busy = bool(self._held)

    def _expand(self):
        if self._full_t is not None:
            self._t = [self._full_t] * self.n
            self._full_t = None
            self._all_named = True

    def _part(self, t_ns: int, layout, names, position, velocity):
        kind, slots, idx, held_idx, unknown = layout
        n = len(names)
        if not (self._all_named or self._full_t is not None):
            # joints of the model no message has named yet, and names it does not have: a wrong
            # model or joint_names, said as before (until every model joint has been named once:
            # a robot's other publishers may simply not have started)
            named = self._named
            for s in slots:
                named[s] = True
            if all(named):
                self._all_named = True
            elif unknown and not held_idx:
                missing = [nm for nm, f in zip(self.joint_names, named) if not f]
                raise Rejected(Reason.UNKNOWN_JOINT, f"unknown joint(s) {list(unknown)}, missing {missing}")
        if kind == _NONE:
            if not held_idx:
                self.counts["ignored"] += 1
                return None
            if len(position) == 0:
                raise Rejected(Reason.EMPTY_POSITION, "position is empty")
            self._held.update(self._held_pairs(held_idx, position, n))
            self._busy = bool(self._held) or self._busy
            return None
        if self._full_t is not None:
            self._expand()
        stamps = self._t
        for s in slots:
            if stamps[s] != t_ns:
                break
        else:
            raise Rejected(Reason.STAMP_REPEATED, f"stamp {t_ns} ns repeats the last one of joint(s) "
                                                  f"{_names_text(self.joint_names[s] for s in slots)}")
        if len(position) == 0:
            raise Rejected(Reason.EMPTY_POSITION, "position is empty")
        every = _floats(position, n, "position")
        q = [every[i] for i in idx]
        if not all(map(math.isfinite, q)):
            raise Rejected(Reason.NON_FINITE, "position contains NaN or inf")
        qd = _pick(velocity, idx, n, "velocity") if len(velocity) else None
        held = tuple((nm, every[i]) for nm, i in held_idx if math.isfinite(every[i])) if held_idx else ()

        stale = None
        pending = self._pending
        if self._n_pending:
            lo, hi = self._lo, self._hi
            if (hi if hi > t_ns else t_ns) - (lo if lo < t_ns else t_ns) > self._skew_ns:
                stale = self._give_up(t_ns)
                lo, hi = self._lo, self._hi
            if self._n_pending:
                self._lo, self._hi = (lo if lo < t_ns else t_ns), (hi if hi > t_ns else t_ns)
            else:
                self._lo = self._hi = t_ns
        else:                                             # the part opens a new state
            self._lo = self._hi = t_ns
        Q, QD = self._q, self._qd
        fresh = 0
        if qd is None:
            for s, v in zip(slots, q):
                Q[s] = v
                QD[s] = None
                stamps[s] = t_ns
                if not pending[s]:
                    pending[s] = True
                    fresh += 1
        else:
            for s, v, w in zip(slots, q, qd):
                Q[s] = v
                QD[s] = w
                stamps[s] = t_ns
                if not pending[s]:
                    pending[s] = True
                    fresh += 1
        self._n_pending += fresh
        if held:
            self._held.update(held)
        self._busy = True
        if self._n_pending < self.n:
            if stale is not None:
                raise stale
            return None
        out = _assembled((self._hi, list(Q), list(QD), None not in QD, self._flush_held(()), stale))
        self._clear_pending()
        return out

    def _give_up(self, t_ns: int) -> Rejected:
        """The pending state cannot complete within max_skew of the part at ``t_ns``: say which
        joints were not updated in time; keep pending those updates within max_skew of it."""
        bound = self._skew_ns
        stamps, pending = self._t, self._pending
        late = [nm for j, nm in enumerate(self.joint_names) if not pending[j]]
        keep_lo = keep_hi = t_ns
        kept = 0
        for j in range(self.n):
            if pending[j]:
                if abs(stamps[j] - t_ns) <= bound:
                    kept += 1
                    keep_lo, keep_hi = min(keep_lo, stamps[j]), max(keep_hi, stamps[j])
                else:
                    pending[j] = False
        self._n_pending = kept
        self._lo, self._hi = keep_lo, keep_hi
        known = [stamps[self._slot[nm]] for nm in late if stamps[self._slot[nm]] is not None]
        if len(known) == len(late):
            age = f"updated last {abs(t_ns - max(known)) * 1e-6:.3g} ms or more away from it"
        else:
            age = "some never received"
        return Rejected(Reason.STALE_JOINT,
                        f"joint(s) {_names_text(late)} not updated within joint_states_max_skew "
                        f"({bound * 1e-6:g} ms) of the part stamped {t_ns} ns ({age}): that state is "
                        f"not answered")


# ---- q̇ from positions ---------------------------------------------------------------------------
def _wrapped(x: float) -> float:
    """``x`` in [-π, π): the shortest signed turn."""
    return x - TWO_PI * math.floor((x + math.pi) / TWO_PI)


class VelocityEstimator:
    """q̇ where a state does not give it: from the positions over the stamps, causally.

    ``estimate(t_ns, q, qd, restart=False)`` returns ``(qd, how, pending)`` without changing the
    estimator; ``commit(pending)`` makes that sample the previous one (call it once the state is
    answered, and for ``FIRST``), so a state refused after its estimate never enters it -- the
    protocol of the node's ``AccelerationEstimator``. ``qd``: n entries, floats or None (not
    given). ``how``:

    * ``GIVEN``: every entry given; returned as is (the history restarts: a later state without
      velocity starts afresh);
    * ``ESTIMATED``: the entries not given estimated, the given ones kept;
    * ``FIRST``: no earlier position within ``max_dt`` (the first sample, a gap, a ``reset()``, a
      stamp not after the last, or ``restart=True``): no estimate, ``qd`` is None -- the state is
      not answered (a q̇ of 0 would make q̈ jump at the next one), but its positions are kept.

    The estimate at t_k, with h₁ = t_k − t_{k−1} and h₂ = t_{k−1} − t_{k−2}, is the slope at t_k of
    the parabola through the last three positions: s₁ + (s₁ − s₂)·h₁/(h₁ + h₂), sᵢ the chords'
    slopes (second-order accurate on any stamps; the chord s₁ when only two positions are there).
    ``continuous`` (per joint, :func:`continuous_joints`) unwraps those joints' positions: each
    step is taken as the shortest turn, so a position published wrapped to (-π, π] gives no jump.
    Then the low-pass of ``AccelerationEstimator`` with the same ``cutoff_hz`` (> 0):
    y_k = y_{k-1} + α (x_k - y_{k-1}), α = dt / (dt + 1/(2π f_c)), started at the first estimate.
    """

    def __init__(self, n: int, cutoff_hz: float = 0.0, max_dt: float = 0.0, continuous=()):
        self.n = n
        self.cutoff_hz = float(cutoff_hz)
        self.max_dt = float(max_dt)
        continuous = tuple(bool(c) for c in continuous) or (False,) * n
        if len(continuous) != n:
            raise ValueError(f"continuous has {len(continuous)} entries for {n} joints")
        self.continuous = continuous
        self._wrap = tuple(j for j, c in enumerate(continuous) if c)
        self.reset()

    def reset(self):
        self._hist = None          # (t1, u1, t2, u2, y): the last two positions (unwrapped), filter

    def _gap(self, dt: float) -> bool:
        return dt <= 0.0 or (self.max_dt > 0.0 and dt > self.max_dt)

    def estimate(self, t_ns: int, q, qd, restart: bool = False) -> tuple:
        if None not in qd:
            return qd, GIVEN, None
        hist = None if restart else self._hist
        u = q.tolist() if hasattr(q, "tolist") else list(q)
        if hist is None:
            return None, FIRST, (t_ns, u, None, None, None)
        t1, u1, t2, u2, y = hist
        dt1 = (t_ns - t1) * 1e-9
        if self._gap(dt1):
            return None, FIRST, (t_ns, u, None, None, None)
        for j in self._wrap:                   # the shortest turn from the previous (unwrapped) angle
            u[j] = u1[j] + _wrapped(u[j] - u1[j])
        if t2 is None or self._gap((t1 - t2) * 1e-9):
            raw = [(a - b) / dt1 for a, b in zip(u, u1)]
        else:                                  # s1 + (s1 - s2)·h1/(h1 + h2)
            dt2 = (t1 - t2) * 1e-9
            w = dt1 / (dt1 + dt2)
            raw = [(a - b) / dt1 + ((a - b) / dt1 - (b - c) / dt2) * w for a, b, c in zip(u, u1, u2)]
        if self.cutoff_hz > 0.0 and y is not None:
            alpha = dt1 / (dt1 + 1.0 / (2.0 * math.pi * self.cutoff_hz))
            raw = [p + alpha * (x - p) for x, p in zip(raw, y)]
        out = [e if g is None else g for e, g in zip(raw, qd)]
        return out, ESTIMATED, (t_ns, u, t1, u1, raw)

    def commit(self, pending):
        self._hist = pending


# ---- offline ------------------------------------------------------------------------------------
class NodeState(NamedTuple):
    """A state the node answers: stamp, q and q̇ in model order (floats), whether any q̇ was
    estimated from positions, the held joints' positions to hold before it (see ``Assembled``;
    also those of states since the last answer that were not answered, in order: hold them in
    turn) and the index of the message that made it."""
    t_ns: int
    q: list
    qd: list
    velocity_estimated: bool
    held: tuple
    index: int


class Refusal(NamedTuple):
    """A message the node refuses (or, for stale_joint, the state it gives up): the message index,
    the reason and its detail."""
    index: int
    reason: Reason
    detail: str


def offline_states(messages: Iterable, joint_names, held_names=(), max_skew_s: float = DEFAULT_MAX_SKEW_S,
                   cutoff_hz: float = 0.0, max_dt: float = 0.5, continuous=()) -> Iterator:
    """What the node answers for ``messages``, (t_ns, names, position, velocity) values in arrival
    order (a bag's file order): :class:`NodeState` per answered state and :class:`Refusal` per
    refused message, in order. The same steps as the node: the assembler, the order check (an
    answered stamp must be after the last one: stamp_repeated / stamp_backwards, no clock-reset
    detection offline), then q̇ from positions where not given (``VelocityEstimator``, a state with
    ``FIRST`` is not answered: no item). q̈ is not computed here: the node's causal estimate of it
    (``AccelerationEstimator``, the analysis's ``backward``) or an offline one goes on from q̇.
    The defaults are the node's (``joint_states_max_skew``, ``acceleration_cutoff_hz``,
    ``acceleration_max_dt``); ``continuous``: :func:`continuous_joints` of the model, as the node
    takes it (default: none unwrapped)."""
    asm = JointStateAssembler(joint_names, held_names, max_skew_s)
    vel = VelocityEstimator(asm.n, cutoff_hz, max_dt, continuous)
    last = None
    held = ()                     # held positions of states not answered: the node holds them anyway
    for index, (t_ns, names, position, velocity) in enumerate(messages):
        try:
            state = asm.add(int(t_ns), names, position, velocity)
        except Rejected as r:
            yield Refusal(index, r.reason, r.detail)
            continue
        if state is None:
            continue
        if state.stale is not None:
            yield Refusal(index, state.stale.reason, state.stale.detail)
        held += state.held
        t = state.t_ns
        if last is not None and t <= last:
            reason = Reason.STAMP_REPEATED if t == last else Reason.STAMP_BACKWARDS
            yield Refusal(index, reason, f"stamp {t} ns is not after the last answered {last} ns")
            continue
        qd, how, pending = vel.estimate(t, state.q, state.qd)
        vel.commit(pending)
        last = t
        if how == FIRST:
            continue
        yield NodeState(t, state.q, qd, how == ESTIMATED, held, index)
        held = ()
