"""One state at a time, from floats: the call for a caller that evaluates sample by sample (the node).

    from ledyn_ros.dynamics import OneState, load_model
    arm = OneState(load_model("puma560").with_payload(1.0))
    arm.compile()                          # machine code now (numba), not after 200 calls; the status
    tau = arm.total(q, qd, qdd)            # F of eq. (2): a tuple of n floats
    parts = arm.split(q, qd, qdd)          # .inertial .coriolis .gravity .total, tuples of n floats
    getattr(parts, "coriolis")             # a part by name
    arm.compiled, arm.status               # machine code or not, and why

q, q̇, q̈ are sequences of n finite floats in model order, already checked by the caller (the node
checks messages at its edge; ``split_torques`` and ``inverse_dynamics`` check arrays and then come
here): no conversion, no check, no numpy on the way to the kernel. ``total`` is the plain recursive
Newton-Euler pass; ``split`` the split pass, whose ``total`` equals it to rounding (not bit for bit).
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

from . import jit
from .newton_euler import kernels


class Parts(NamedTuple):
    """The report's split of F = D(q)q̈ + C(q, q̇) + G(q) (eq. 2) for one state, n floats each:
    inertial D(q)q̈ = Σ_j P_ij q̈_j, coriolis Σ_jk P_ijk q̇_j q̇_k, gravity P_i, and their total."""
    inertial: tuple
    coriolis: tuple
    gravity: tuple
    total: tuple


_parts = partial(tuple.__new__, Parts)    # Parts from the kernel's 4 tuples, no Python frame on the way


class OneState:
    """The one-state inverse dynamics of ``model`` (a :class:`~ledyn_ros.dynamics.RobotModel`,
    payload included); cheap to make again for the same model (its kernels are derived once)."""

    def __init__(self, model):
        self.model = model
        self.n = model.n
        k = kernels(model)
        self._split, self._total, self._pay = k.split, k.total, k.payload
        self._status = None

    def total(self, q, qd, qdd) -> tuple:
        """F of eq. (2), n floats."""
        return self._total.one(*q, *qd, *qdd, *self._pay)

    def split(self, q, qd, qdd) -> Parts:
        """The three parts and their total, each n floats."""
        return _parts(self._split.one(*q, *qd, *qdd, *self._pay))

    def compile(self) -> str:
        """Both kernels in machine code now (``jit.py``) instead of after ``jit.AUTO_AFTER`` calls;
        returns :attr:`status`."""
        if jit.mode() == "off":
            self._status = "off (LEDYN_JIT=off)"
        else:
            self._total.compiled()
            self._split.compiled()
            self._status = self._split.jit_status
        return self._status

    @property
    def compiled(self) -> bool:
        """Whether both kernels run as machine code now."""
        return self._split.is_compiled and self._total.is_compiled

    @property
    def status(self) -> str:
        """What was done to compile the kernels, or why they stay Python ("not compiled" before
        :meth:`compile` or the automatic switch)."""
        return self._status or self._split.jit_status
