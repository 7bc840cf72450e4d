"""The node's q̈ for recorded joint_states, without its model (the run tables of a node bag): the
joints assembled (parts, positions only: ``assembly``), the stamps ordered (clock resets included),
q̇ estimated from positions where a message has none and q̈ estimated as the session does, with the
options of a :class:`~ledyn_ros.pipeline.session.Config`. ROS-free."""
from __future__ import annotations

from .acceleration import AccelerationEstimator
from .assembly import FIRST, JointStateAssembler, VelocityEstimator
from .joints import JointMatcher
from .timeline import StampOrder


class NodeEstimate:
    """``take(t_ns, names, position, velocity)`` -> (t_ns, q, qd, qdd or None: the node answered
    it without an estimate), None (a part waiting for the others, or the first positions-only
    state: the node answers nothing) or raises Rejected; ``t_ns`` is the state's stamp (the newest
    part's). The node moves its estimates and its order check only with a state it answered: call
    ``answered()`` once the last state taken is known to have been answered (its outputs are in
    the bag), before the next ``take``. ``continuous``: ``assembly.continuous_joints`` of the
    model, where it is known (default: none unwrapped)."""

    def __init__(self, joint_names, config, held_names=(), continuous=()):
        self.matcher = JointMatcher(joint_names)
        names = self.matcher.joint_names
        self.assembler = JointStateAssembler(names, held_names, config.joint_states_max_skew)
        self.order = StampOrder(int(config.clock_reset_step * 1e9), config.clock_reset_after)
        self.estimator = AccelerationEstimator(len(names), config.acceleration_cutoff_hz,
                                               config.acceleration_max_dt)
        self.velocity = VelocityEstimator(len(names), config.acceleration_cutoff_hz, config.acceleration_max_dt,
                                          continuous)
        self._velocity_live = False   # the q̇ estimate holds positions (the session's _vel_live)
        self.last = None              # (stamp, the estimators' pending states) of the last state taken

    def take(self, t_ns: int, names, position, velocity):
        self.last = None
        state = self.assembler.add(t_ns, names, position, velocity)
        if state is None:
            return None
        t, q, qd = state.t_ns, state.q, state.qd
        reset = self.order.check(t, False)
        vpend = None
        if not state.velocity_given:
            qd, how, vpend = self.velocity.estimate(t, q, qd, restart=reset)
            if how is FIRST:          # taken, not answered (the session's rule)
                self.velocity.commit(vpend)
                self._velocity_live = True
                self.order.accept(t)
                return None
        qdd, estimated, pending = self.estimator.estimate(t, qd, restart=reset)
        self.last = (t, pending, vpend)
        return t, q, qd, (qdd if estimated else None)

    def answered(self) -> None:
        if self.last is not None:
            t, pending, vpend = self.last
            self.estimator.commit(pending)
            if vpend is not None:
                self.velocity.commit(vpend)
                self._velocity_live = True
            elif self._velocity_live:
                self.velocity.reset()
                self._velocity_live = False
            self.order.accept(t)
            self.last = None
