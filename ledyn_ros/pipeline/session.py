"""The node's rules in one object: a state goes in, a :class:`Sample` (or a :class:`Rejected`
with its reason) comes out. The node (``ledyn_ros.ros.inverse_dynamics_node``) decodes messages
into plain values and publishes what comes out; the analysis (``ledyn_ros.analysis.session_replay``)
feeds a bag's recorded inputs through the same object. ROS-free.

    s = Session(Config(acceleration_cutoff_hz=50.0))
    s.set_model(load_model("puma560"))
    s.set_payload(1.0, (0, 0, 0.05), np.eye(3) * 1e-3, "link_6")  # a Rejected, or None
    out = s.joint_state(t_ns, names, position, velocity, t_rx_ns)
    if isinstance(out, Sample):
        out.total; out.split(); out.output("effort_command")     # the parts computed on demand
        s.commit(out)                                           # answered: the estimate moves on

A state is checked in this order (each failure is its reason, counted in ``stats``): a model
(``no_model``); the joints (``joints.FullStates``, the one replaceable step that turns one
message's values into (t, q, q̇); by default ``assembly.JointStateAssembler``: a state from one message
or from parts within ``joint_states_max_skew`` (``stale_joint``), q̇ from positions where a message has
none, held joints' live positions); the model's limits (``limits``); the stamp against the receive
time (``stamp_future``) and the input's order (``timeline.StampOrder``, with its clock resets);
the q̈ estimate (``acceleration``) and the torques (``non_finite``). Nothing rejected moves the
estimate or the order: only :meth:`Session.commit` does.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, fields, replace

from ..dynamics.metric import coriolis_error_list
from .acceleration import AccelerationEstimator
from .arm import Arm
from .assembly import ESTIMATED, FIRST, GIVEN, JointStateAssembler, VelocityEstimator, continuous_joints
from .joints import FullStates, JointMatcher, point_lists
from .limits import Limits
from .payload import checked_payload
from .reasons import Reason, Rejected
from .timeline import StampOrder, check_future, check_range

STATE_SOURCES = ("joint_states", "reference")
INPUTS = ("joint_states", "reference", "payload", "robot_description")
# the outputs of a sample by name, ~/total first (it goes out first)
OUTPUTS = ("total", "inertial", "coriolis", "gravity", "effort_command", "coriolis_error", "friction")
PART_OUTPUTS = ("inertial", "coriolis", "gravity")
FRICTION = "friction"                  # a command term and an output; no part of eq. (2)'s F


def friction_terms(model):
    """The model's friction as the per-sample call takes it, computed once per model
    (``RobotModel.derived``): (f_v, f_c, τ_0 or None, I_a or None) tuples of its coordinates (None
    where the model has no torque offset, no armature), or None for a model without friction."""
    def make():
        if not model.has_friction:
            return None
        joints = [model.joints[i] for i in model.coordinates]
        offset = tuple(float(j.torque_offset) for j in joints) if any(j.torque_offset for j in joints) else None
        armature = tuple(float(j.armature) for j in joints) if model.has_armature else None
        return (tuple(float(j.damping) for j in joints), tuple(float(j.friction) for j in joints), offset,
                armature)
    return model.derived("session.friction_terms", make)


def friction_list(terms, qd, qdd) -> list:
    """f_v·q̇ + f_c·sign(q̇) + τ_0 + I_a·q̈ per joint (``terms`` of :func:`friction_terms`), the same
    floats as ``RobotModel.friction_torque`` (the same operations in the same order); zeros for
    None. The rotor inertia's I_a·q̈ takes the sample's q̈: from the reference exact, from
    joint_states the estimate (as the inertial part)."""
    if terms is None:
        return [0.0] * len(qd)
    out = [v * w + c * ((w > 0.0) - (w < 0.0)) for v, c, w in zip(terms[0], terms[1], qd)]
    if terms[2] is not None:
        out = [f + o for f, o in zip(out, terms[2])]
    if terms[3] is not None:
        out = [f + a * x for f, a, x in zip(out, terms[3], qdd)]
    return out


@dataclass(frozen=True)
class Config:
    """What the session needs to be rebuilt (the node's parameters of the same names; times in s).
    ``metadata()`` / ``from_metadata()``: as text, for a bag's metadata."""
    state_source: str = "joint_states"
    payload_model: str = "rigid_body"
    command_terms: tuple = ("coriolis", "gravity")     # resolved (params.command_terms)
    joint_names: tuple = ()
    acceleration_cutoff_hz: float = 0.0
    acceleration_max_dt: float = 0.5
    stamp_future_limit: float = 60.0
    clock_reset_step: float = 1.0
    clock_reset_after: int = 10
    velocity_limit_factor: float = 3.0
    position_limit_margin: float = 3.0
    joint_states_max_skew: float = 0.005

    def metadata(self) -> dict:
        out = {}
        for f in fields(self):
            v = getattr(self, f.name)
            out[f.name] = ",".join(v) if isinstance(v, tuple) else repr(v) if isinstance(v, float) else str(v)
        return out

    @classmethod
    def from_metadata(cls, meta: dict) -> "Config":
        """The config of a bag's metadata (keys not there keep their defaults)."""
        kw = {}
        for f in fields(cls):
            if f.name not in meta or meta[f.name] is None:
                continue
            text = str(meta[f.name])
            default = getattr(cls, f.name)
            if isinstance(default, tuple):
                kw[f.name] = tuple(s.strip() for s in text.split(",") if s.strip())
            elif isinstance(default, float):
                kw[f.name] = float(text)
            elif isinstance(default, int):
                kw[f.name] = int(text)
            else:
                kw[f.name] = text
        return cls(**kw)


class Stats:
    """Counters for diagnostics; the per-period ones are reset at each status (``new_period``)."""

    def __init__(self):
        self.rejected = {r.value: 0 for r in Reason}
        self.received = {k: 0 for k in INPUTS}
        self.computed = 0
        self.not_estimated = 0
        self.velocity_estimated = 0            # answered states with q̇ estimated from positions
        self.velocity_not_estimated = 0        # positions-only states taken, not answered (FIRST)
        self.clock_resets = 0
        self.new_period()

    def new_period(self):
        self.period_start = time.monotonic()
        self.period_inputs = self.period_computed = self.period_rejected = 0
        self.period_time_sum = self.period_time_max = 0.0

    def timed(self, dt: float) -> None:
        """The compute time of an answered sample (s)."""
        self.period_time_sum += dt
        if dt > self.period_time_max:
            self.period_time_max = dt


class Sample:
    """One answered state: ``t_ns``, ``q``, ``qd``, ``qdd`` (float lists, model order), ``total``
    (F of eq. 2, computed); the split, the effort command, the report's error and the joints'
    friction (:meth:`friction`, no part of F) are computed on the first ask (:meth:`split`,
    :meth:`output`). ``memo`` is the caller's (rendered bytes)."""
    __slots__ = ("session", "arm", "source", "t_ns", "q", "qd", "qdd", "total", "estimated", "reset",
                 "pending", "velocity", "parts", "memo", "_out", "_friction")

    def __init__(self, session, arm, source, t_ns, q, qd, qdd, total, estimated, reset, pending):
        self.session, self.arm, self.source = session, arm, source
        self.t_ns, self.q, self.qd, self.qdd, self.total = t_ns, q, qd, qdd, total
        self.estimated, self.reset, self.pending = estimated, reset, pending
        self.velocity = None                 # the q̇ estimate's pending state, where q̇ was estimated
        self.parts = None
        self.memo = {}
        self._out = None
        self._friction = None

    def split(self):
        """The parts (``dynamics.one_state.Parts``), or a Rejected (non_finite, counted) when they
        overflow (which a finite total makes all but impossible); never NaN."""
        if self.parts is None:
            parts = self.arm.dynamics.split(self.q, self.qd, self.qdd)
            if not all(map(math.isfinite, sum(parts, ()))):
                return self.session.refuse(Rejected(Reason.NON_FINITE, "torque parts overflow to inf/NaN"))
            self.parts = parts
        return self.parts

    def outputs(self) -> dict:
        """The floats of every output by name (:data:`OUTPUTS`) but ``friction`` (:meth:`friction`, computed
        only for its readers), after :meth:`split`; computed once."""
        out = self._out
        if out is None:
            p = self.parts
            terms = self.session.config.command_terms
            if FRICTION in terms:
                cmd = self._term(terms[0])
                for term in terms[1:]:
                    cmd = [a + b for a, b in zip(cmd, self._term(term))]
            else:                                    # the plain parts, as before
                cmd = getattr(p, terms[0])
                for term in terms[1:]:
                    cmd = [a + b for a, b in zip(cmd, getattr(p, term))]
            out = self._out = {"total": self.total, "inertial": p.inertial, "coriolis": p.coriolis,
                               "gravity": p.gravity, "effort_command": cmd,
                               "coriolis_error": coriolis_error_list(p.coriolis, self.total)}
        return out

    def _term(self, term: str):
        return self.friction() if term == FRICTION else getattr(self.parts, term)

    def friction(self) -> list:
        """The joints' friction f_v·q̇ + f_c·sign(q̇) + τ_0 + I_a·q̈ (the model's ``<dynamics damping
        friction ledyn:offset ledyn:armature>``; zeros without), beside eq. (2)'s F: ~/total and the split never hold it. Computed once."""
        f = self._friction
        if f is None:
            f = self._friction = friction_list(friction_terms(self.arm.bare), self.qd, self.qdd)
        return f

    def output(self, name: str):
        """The floats of one output by name (:data:`OUTPUTS`); the split first (:meth:`split`)."""
        if name == "total":
            return self.total
        return self.friction() if name == FRICTION else self.outputs()[name]


class Session:
    """See the module doc. ``log(level, text)`` (optional) hears what the node logs: clock resets.
    ``joint_step(joint_names)`` makes the joint-state step for a model (default
    :class:`~ledyn_ros.pipeline.joints.FullStates`): an object with ``take(t_ns, names, position,
    velocity, t_rx_ns)`` -> (t_ns, q, qd) in model order, None (not complete yet) or raises
    Rejected, and ``reset()`` (a new timeline). None (the default): the assembler
    (``assembly.JointStateAssembler`` with ``VelocityEstimator``; a step with ``add`` is taken as one)."""

    def __init__(self, config: Config = Config(), log=None, joint_step=None):
        self.config = config
        self.stats = Stats()
        self.arm: Arm | None = None
        self.pending_payload = None            # a payload heard before the model arrived
        self._log = log or (lambda level, text: None)
        self._joint_step = joint_step          # None: the assembler (parts, positions only)
        self._joints = None                    # the joint-state step of the model (joint_step)
        self._assembling = False               # _joints is a JointStateAssembler (add, not take)
        self._vel = VelocityEstimator(0, config.acceleration_cutoff_hz, config.acceleration_max_dt)
        self._vel_live = False                 # the q̇ estimate holds positions of answered states
        self._ref = None                       # the reference's joint matcher
        self._limits = None
        self._order = {}
        self._accel = AccelerationEstimator(0, config.acceleration_cutoff_hz, config.acceleration_max_dt)
        self.configure()

    # ---- configuration -------------------------------------------------------------------------
    def configure(self, **changes) -> None:
        """Take new config values (the node's run-time parameters). A new state source restarts the
        timeline; a new payload_model re-joins the payload (raises Rejected when it cannot)."""
        old, cfg = self.config, replace(self.config, **changes)
        if self.arm is not None and cfg.payload_model != old.payload_model:
            self.arm = self.arm.with_payload(self.arm.payload, cfg.payload_model)
        self.config = cfg
        self._accel.cutoff_hz, self._accel.max_dt = cfg.acceleration_cutoff_hz, cfg.acceleration_max_dt
        self._vel.cutoff_hz, self._vel.max_dt = cfg.acceleration_cutoff_hz, cfg.acceleration_max_dt
        if self._assembling:
            self._joints.max_skew_s = cfg.joint_states_max_skew
        step, after = int(cfg.clock_reset_step * 1e9), int(cfg.clock_reset_after)
        if not self._order:
            self._order = {src: StampOrder(step, after) for src in STATE_SOURCES}
        for order in self._order.values():
            order.reset_step_ns, order.reset_after = step, after
        self._future_ns = int(cfg.stamp_future_limit * 1e9)
        if self.arm is not None:
            self._limits = Limits.of(self.arm.bare, cfg.velocity_limit_factor, cfg.position_limit_margin,
                                     self.arm.names)
        if cfg.state_source != old.state_source:
            self.restart_timeline()

    def set_model(self, bare, whole=None) -> Rejected | None:
        """Take ``bare`` (and the tree of a chain with held joints) as the model (raises
        ConfigError on joint_names that do not fit it). The payload in effect (or one heard before
        a model) is carried on; a payload the new model refuses is returned (counted) and dropped."""
        arm = Arm.of(bare, self.config.joint_names, whole)
        payload = self.arm.payload if self.arm is not None else None
        if self.pending_payload is not None:
            payload, self.pending_payload = self.pending_payload, None
        refused = None
        try:
            arm = arm.with_payload(payload, self.config.payload_model)
        except Rejected as r:
            refused = self.refuse(r)
            arm = arm.with_payload(None, self.config.payload_model)
        cfg = self.config
        self._accel = AccelerationEstimator(bare.n, cfg.acceleration_cutoff_hz, cfg.acceleration_max_dt)
        if self._joint_step is None:
            self._joints = JointStateAssembler(arm.names, arm.held.joint_names if arm.held is not None else (),
                                               cfg.joint_states_max_skew)
            self._assembling = True
        else:
            self._joints = self._joint_step(arm.names)
            self._assembling = hasattr(self._joints, "add")
        self._vel = VelocityEstimator(bare.n, cfg.acceleration_cutoff_hz, cfg.acceleration_max_dt,
                                      continuous_joints(bare))
        self._vel_live = False
        self._ref = JointMatcher(arm.names)
        self._limits = Limits.of(bare, cfg.velocity_limit_factor, cfg.position_limit_margin, arm.names)
        self.arm = arm
        return refused

    def payload_for(self, mass, com, inertia, frame: str) -> tuple:
        """The payload checked (``payload.checked_payload``) for the current model; raises Rejected
        (not counted). Without a model, only finiteness and mass are checked."""
        frames = self.arm.frames if self.arm is not None else (frame,)
        return checked_payload(mass, com, inertia, frame, frames)

    def set_payload(self, mass, com, inertia, frame: str) -> Rejected | None:
        """Carry a payload (mass, com (3), inertia (3x3 or 9) about the COM, frame_id): None when
        taken (or kept for the model to come), else the Rejected (counted); the previous payload
        stays in effect then. (``stats.received`` is the caller's to count.)"""
        try:
            payload = self.payload_for(mass, com, inertia, frame)
            if self.arm is None:                  # checked again against the model when it arrives
                self.pending_payload = payload
                return None
            self.arm = self.arm.with_payload(payload, self.config.payload_model)
        except Rejected as r:
            return self.refuse(r)
        return None

    # ---- states --------------------------------------------------------------------------------
    def refuse(self, r: Rejected) -> Rejected:
        """Count ``r`` (a rejection of the node's edge or of a rule) and return it."""
        st = self.stats
        st.rejected[r.reason.value] += 1
        st.period_rejected += 1
        return r

    def drives(self, source: str) -> bool:
        """Count an input; True if it drives the outputs (``state_source``). One that does not is
        neither answered nor rejected."""
        st = self.stats
        st.received[source] += 1
        if self.config.state_source != source:
            return False
        st.period_inputs += 1
        return True

    def joint_state(self, t_ns: int, names, position, velocity, t_rx_ns: int):
        """One joint_states message as plain values (its checked stamp, names, position,
        velocity, the receive time on the node's clock; ``drives`` counted it): a Sample, a
        Rejected (counted) or None (the joint-state step waits for more)."""
        try:
            arm = self.arm
            if arm is None:
                raise Rejected(Reason.NO_MODEL, "no model yet (waiting for robot_description)")
            if self._assembling:
                return self._assembled(arm, t_ns, names, position, velocity, t_rx_ns)
            got = self._joints.take(t_ns, names, position, velocity, t_rx_ns)
            if got is None:
                return None
            t, q, qd = got
            if self._limits.active:
                self._limits.check(q, qd)
            if arm.held is not None:                  # joints off the chain: their latest position
                arm.dynamics.hold([(nm, position[i]) for nm, i in arm.held.pairs(names)])
            lim = self._future_ns
            if lim > 0 and t_rx_ns > 0 and t - t_rx_ns > lim:
                check_future(t, t_rx_ns, lim)
            reset = self._order["joint_states"].check(t, False)   # no acceleration from a repeat
            qdd, estimated, pending = self._accel.estimate(t, qd, restart=reset)
        except Rejected as r:
            return self.refuse(r)
        return self._sample(arm, "joint_states", t, q, qd, qdd, estimated, reset, pending)

    def _assembled(self, arm, t_ns, names, position, velocity, t_rx_ns):
        """joint_state through the assembler (``assembly``'s sequence): a full message with
        velocities goes the way it always went, bit for bit; parts and positions only are
        assembled, q̇ estimated from positions where not given. Raises Rejected."""
        state = self._joints.add(t_ns or t_rx_ns, names, position, velocity)
        if state is None:                             # waiting for the other parts
            return None
        if state.stale is not None:                   # a state given up; this one goes on
            self.refuse(state.stale)
        t, q, qd = state.t_ns, state.q, state.qd
        given = state.velocity_given
        if given and self._limits.active:
            self._limits.check(q, qd)
        if arm.held is not None and state.held:       # joints off the chain: their live positions
            arm.dynamics.hold(state.held)
        lim = self._future_ns
        if lim > 0 and t_rx_ns > 0 and t - t_rx_ns > lim:
            check_future(t, t_rx_ns, lim)
        order = self._order["joint_states"]
        reset = order.check(t, False)                 # no acceleration from a repeat
        if given:
            vpend, how = None, GIVEN
        else:
            qd, how, vpend = self._vel.estimate(t, q, qd, restart=reset)
            if how is FIRST:                          # no earlier position: taken, not answered
                self._vel.commit(vpend)
                self._vel_live = True
                self.stats.velocity_not_estimated += 1
                if reset:
                    self.clock_reset(f"joint_states stamps went back from {order.last} to {t} ns")
                order.accept(t)
                return None
            if self._limits.active:
                self._limits.check(q, qd)
        qdd, estimated, pending = self._accel.estimate(t, qd, restart=reset)
        sample = self._sample(arm, "joint_states", t, q, qd, qdd, estimated, reset, pending)
        if how is not GIVEN and sample.__class__ is Sample:
            sample.velocity = vpend                   # committed with it (commit)
        return sample

    def reference(self, t_ns: int, from_start_ns: int, names, positions, velocities, accelerations,
                  t_rx_ns: int):
        """The first point of a reference trajectory as plain values (the header's checked stamp,
        its time_from_start checked, names, its three arrays, the receive time): a Sample or a
        Rejected (counted). The state is the one at stamp + time_from_start."""
        try:
            arm = self.arm
            if arm is None:
                raise Rejected(Reason.NO_MODEL, "no model yet (waiting for robot_description)")
            q, qd, qdd = point_lists(names, positions, velocities, accelerations, self._ref)
            t = (t_ns or t_rx_ns) + from_start_ns          # the time the first point describes
            check_range(t, "header stamp + time_from_start")
            if self._limits.active:
                self._limits.check(q, qd)
            check_future(t, t_rx_ns, self._future_ns)
            reset = self._order["reference"].check(t, True)
        except Rejected as r:
            return self.refuse(r)
        return self._sample(arm, "reference", t, q, qd, qdd, True, reset, None)

    def _sample(self, arm, source, t, q, qd, qdd, estimated, reset, pending):
        if not all(map(math.isfinite, qdd)):         # q̈ of an absurd velocity step overflows
            return self.refuse(Rejected(Reason.NON_FINITE, "acceleration estimate overflows to inf"))
        # ~/total from the plain RNEA pass (60 % of the split's work): the latency that matters.
        # The parts follow from the split pass; their sum equals it to rounding.
        total = arm.dynamics.total(q, qd, qdd)
        if not all(map(math.isfinite, total)):       # e.g. overflow at absurd speeds: publish no NaN
            return self.refuse(Rejected(Reason.NON_FINITE, "torques overflow to inf/NaN"))
        return Sample(self, arm, source, t, q, qd, qdd, total, estimated, reset, pending)

    def commit(self, sample: Sample) -> None:
        """``sample`` was answered: counted, and it moves the estimate and the order check (a clock
        reset is counted and said)."""
        st = self.stats
        st.computed += 1
        st.period_computed += 1
        order = self._order[sample.source]
        if sample.source == "joint_states":
            self._accel.commit(sample.pending)
            if not sample.estimated:
                st.not_estimated += 1
            if sample.velocity is not None:          # q̇ estimated from positions
                self._vel.commit(sample.velocity)
                self._vel_live = True
                if not st.velocity_estimated:
                    self._log("info", "joint_states without velocities: q̇ estimated from positions "
                                      "(acceleration_cutoff_hz filters it; counted in velocity_estimated)")
                st.velocity_estimated += 1
            elif self._vel_live:                     # velocities given again: a later estimate starts afresh
                self._vel.reset()
                self._vel_live = False
        if sample.reset:
            self.clock_reset(f"{sample.source} stamps went back from {order.last} to {sample.t_ns} ns")
        order.accept(sample.t_ns)

    def clock_reset(self, why: str) -> None:
        self.stats.clock_resets += 1
        self._log("warning", f"clock reset ({why}): order check and acceleration estimate restarted "
                             f"[{self.stats.clock_resets} so far]")

    def restart_timeline(self) -> None:
        """Every input's stamps start a new timeline (a clock that jumped back, a new source)."""
        for order in self._order.values():
            order.reset()
        self._accel.reset()
        self._vel.reset()
        if self._joints is not None:
            self._joints.reset()

    # ---- diagnostics ---------------------------------------------------------------------------
    def diagnostics(self, node: dict | None = None) -> list:
        """(key, text) pairs of the node's diagnostics, in their documented order; ``node`` gives
        what the session does not know: model_error, model_from, payload_from, recorder, rerun."""
        node = node or {}
        st, arm, cfg = self.stats, self.arm, self.config
        span = max(time.monotonic() - st.period_start, 1e-9)
        kv = [("model", arm.bare.name if arm else "(none)"), ("model_error", node.get("model_error") or "none"),
              ("joint_names", ",".join(arm.names) if arm else ""), ("state_source", cfg.state_source),
              ("input_rate_hz", f"{st.period_inputs / span:.1f}"),
              ("output_rate_hz", f"{st.period_computed / span:.1f}"),
              ("compute_time_mean_us",
               f"{1e6 * st.period_time_sum / st.period_computed:.1f}" if st.period_computed else "n/a"),
              ("compute_time_max_us", f"{1e6 * st.period_time_max:.1f}" if st.period_computed else "n/a"),
              ("computed_total", str(st.computed)),
              ("acceleration_not_estimated", str(st.not_estimated)),
              ("velocity_estimated", str(st.velocity_estimated)),
              ("velocity_not_estimated", str(st.velocity_not_estimated)),
              ("clock_reset", str(st.clock_resets)),
              ("rejected_total", str(sum(st.rejected.values())))]
        kv += [(f"rejected.{k}", str(v)) for k, v in st.rejected.items()]
        kv += [(f"received.{k}", str(v)) for k, v in st.received.items()]
        kv += [("model_from", node.get("model_from") or "(none)"), ("payload_model", cfg.payload_model)]
        if arm is not None and arm.payload is not None and arm.payload[0] > 0:
            mass, com, inertia, frame = arm.payload
            kv += [("payload_mass_kg", repr(mass)), ("payload_com_m", " ".join(repr(float(c)) for c in com)),
                   ("payload_inertia_kgm2", " ".join(repr(float(inertia[i, j]))
                                                     for i, j in ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)))),
                   ("payload_frame", frame)]
        else:
            kv += [("payload_mass_kg", "0.0"), ("payload_frame", "")]
        kv.append(("payload_from", node.get("payload_from") or "(none)"))
        kv += [("command_terms", ",".join(cfg.command_terms)),
               ("kernels", arm.dynamics.status if arm else "(no model)"),
               ("recorder", node.get("recorder", "off")), ("rerun", node.get("rerun", "off"))]
        return kv


def config_fields() -> tuple:
    """The names of :class:`Config`'s fields (the node's parameters the session takes)."""
    return tuple(f.name for f in fields(Config))
