"""Plausibility of a state against the model's joint limits (URDF ``<limit>``, YAML ``limits``).

A state whose velocity is above ``velocity_factor`` times a joint's velocity limit, or whose
position is more than ``position_margin`` (rad or m) outside a joint's [lower, upper], is no
measurement of this arm: it is refused (``velocity_limit``, ``position_limit``), never answered.
Joints without a limit (inf, a continuous joint, a URDF limit with lower == upper, which says
nothing) are not checked; a model without limits is not checked at all. ROS-free, plain floats.
"""
from __future__ import annotations

import math

from .reasons import Reason, Rejected


class Limits:
    """The checks of one model (``of``); ``check(q, qd)`` raises Rejected."""

    def __init__(self, names, velocity: tuple, position: tuple):
        self.names = tuple(names)
        self.velocity = velocity      # ((index, bound), ...): |q̇_i| <= bound
        self.position = position      # ((index, low, high), ...): low <= q_i <= high
        self.active = bool(velocity or position)

    @classmethod
    def of(cls, model, velocity_factor: float, position_margin: float, names=None) -> "Limits":
        """The checks for ``model`` (its joints' ``velocity``, ``lower``, ``upper``): velocity above
        ``velocity_factor`` × limit (0: no velocity check), position more than ``position_margin``
        outside (negative: no position check). ``names``: the joint names shown (model order)."""
        vel, pos = [], []
        slot = {nm: i for i, nm in enumerate(model.joint_names)}   # the state's coordinates: a mimic
        for j in model.joints:                                      # joint follows its master, has none
            i = slot.get(j.name)
            if i is None:
                continue
            v = float(getattr(j, "velocity", math.inf))
            if velocity_factor > 0 and math.isfinite(v) and v > 0:
                vel.append((i, velocity_factor * v))
            lo, hi = float(getattr(j, "lower", -math.inf)), float(getattr(j, "upper", math.inf))
            if position_margin >= 0 and lo < hi and (math.isfinite(lo) or math.isfinite(hi)):
                pos.append((i, lo - position_margin, hi + position_margin))
        return cls(names or model.joint_names, tuple(vel), tuple(pos))

    def check(self, q, qd) -> None:
        for i, bound in self.velocity:
            if abs(qd[i]) > bound:
                raise Rejected(Reason.VELOCITY_LIMIT, f"velocity of '{self.names[i]}' is {qd[i]:.6g}, above "
                                                      f"{bound:.6g} (velocity_limit_factor × the model's limit)")
        for i, lo, hi in self.position:
            x = q[i]
            if x < lo or x > hi:
                raise Rejected(Reason.POSITION_LIMIT, f"position of '{self.names[i]}' is {x:.6g}, outside "
                                                      f"[{lo:.6g}, {hi:.6g}] (the model's limits ± "
                                                      "position_limit_margin)")
