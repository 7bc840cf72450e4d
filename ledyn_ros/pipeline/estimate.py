"""The node's q̈ for recorded joint_states, without its model (the run tables of a node bag): the
joints matched, the stamps ordered (clock resets included) and q̈ estimated as the session does,
with the options of a :class:`~ledyn_ros.pipeline.session.Config`. ROS-free."""
from __future__ import annotations

from .acceleration import AccelerationEstimator
from .joints import JointMatcher, state_lists
from .timeline import StampOrder


class NodeEstimate:
    """``take(t_ns, names, position, velocity)`` -> (q, qd, qdd or None: the node answered it without
    an estimate) or raises Rejected. The node moves its estimate and its order check only with a
    state it answered: call ``answered()`` once the last state taken is known to have been
    answered (its outputs are in the bag), before the next ``take``."""

    def __init__(self, joint_names, config):
        self.matcher = JointMatcher(joint_names)
        self.order = StampOrder(int(config.clock_reset_step * 1e9), config.clock_reset_after)
        self.estimator = AccelerationEstimator(len(self.matcher.joint_names), config.acceleration_cutoff_hz,
                                               config.acceleration_max_dt)
        self.last = None              # (stamp, the estimator's pending state) of the last state taken

    def take(self, t_ns: int, names, position, velocity) -> tuple:
        self.last = None
        q, qd = state_lists(names, position, velocity, self.matcher)
        reset = self.order.check(t_ns, False)
        qdd, estimated, pending = self.estimator.estimate(t_ns, qd, restart=reset)
        self.last = (t_ns, pending)
        return q, qd, (qdd if estimated else None)

    def answered(self) -> None:
        if self.last is not None:
            t, pending = self.last
            self.estimator.commit(pending)
            self.order.accept(t)
            self.last = None
