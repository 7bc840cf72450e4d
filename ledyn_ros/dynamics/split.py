"""The one public call: the joint forces of eq. (2) split into their three parts."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import StateError
from .lagrange_euler import le_split
from .newton_euler import ne_split, ne_total
from .one_state import OneState

METHODS = ("ne", "le")


@dataclass(frozen=True)
class TorqueSplit:
    """Joint forces/torques (N or N·m) of F = D(q)q̈ + C(q, q̇) + G(q), each (n,) or (N, n).

    inertial = D(q) q̈ = Σ_j P_ij q̈_j;  coriolis = Σ_jk P_ijk q̇_j q̇_k;  gravity = P_i;
    total = their sum (eq. 2).
    """
    inertial: np.ndarray
    coriolis: np.ndarray
    gravity: np.ndarray
    total: np.ndarray

    def without_coriolis(self) -> np.ndarray:
        """f1 of the report's §4.2: the joint forces with the Coriolis/centripetal part neglected."""
        return self.inertial + self.gravity


def as_state(model, name: str, x) -> np.ndarray:
    """Validate one state (n,) or a batch (N, n) of finite numbers; raises StateError naming it."""
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError):
        raise StateError(f"must be numbers, got {type(x).__name__}", field=name) from None
    if a.ndim not in (1, 2) or a.shape[-1] != model.n:
        raise StateError(f"must have shape ({model.n},) or (N, {model.n}) for '{model.name}', "
                         f"got {a.shape}", field=name)
    if not np.all(np.isfinite(a)):
        raise StateError("contains NaN or inf", field=name)
    return a


def split_torques(model, q, qd, qdd, method: str = "ne") -> TorqueSplit:
    """Inertial, Coriolis/centripetal and gravity parts and their total, for one state or a batch.

    method="ne": Newton-Euler, symbolically compiled (fast; the default).
    method="le": the report's Lagrange-Euler terms P_ij, P_ijk, P_i (eqs. 7, 16, 10).
    Both are exact; they agree to rounding. The batch path is vectorised and chunked.
    """
    if method == "ne":
        floats, batch = _one_or_batch(model, q, qd, qdd)
        if batch:
            return TorqueSplit(*ne_split(model, *batch))
        res = np.array(sum(_one_state(model).split(*floats), ())).reshape(4, model.n)
        return TorqueSplit(res[0], res[1], res[2], res[3])
    q, qd, qdd = _checked(model, q, qd, qdd)
    if method == "le":
        inertial, coriolis, gravity = le_split(model, q, qd, qdd)
        return TorqueSplit(inertial, coriolis, gravity, inertial + coriolis + gravity)
    raise ValueError(f"method must be one of {METHODS}, got {method!r}")


def inverse_dynamics(model, q, qd, qdd) -> np.ndarray:
    """The total F = D(q)q̈ + C(q, q̇) + G(q) of eq. (2) alone, for one state (n,) or a batch (N, n),
    by the plain recursive Newton-Euler pass: about 60 % of the operations of ``split_torques``,
    for a caller that needs the total first (the node publishes it before the parts)."""
    floats, batch = _one_or_batch(model, q, qd, qdd)
    if batch:
        return ne_total(model, *batch)
    return np.array(_one_state(model).total(*floats))


def _one_state(model) -> OneState:
    return model.derived("one_state", lambda: OneState(model))


def _checked(model, q, qd, qdd):
    """q, qd, qdd as float arrays of one shape, (n,) or (N, n), finite; raises StateError naming
    the one that is not."""
    q, qd, qdd = (as_state(model, nm, x) for nm, x in (("q", q), ("qd", qd), ("qdd", qdd)))
    if not (q.shape == qd.shape == qdd.shape):
        raise StateError(f"q, qd and qdd must have the same shape, got {q.shape}, {qd.shape}, "
                         f"{qdd.shape}", field="qd" if q.shape != qd.shape else "qdd")
    return q, qd, qdd


def _one_or_batch(model, q, qd, qdd):
    """``(floats, None)`` for one state -- (q, qd, qdd) as float lists, for :class:`OneState` -- or
    ``(None, (q, qd, qdd))`` for a batch of checked (N, n) arrays. Finite (n,) float arrays take the
    short way; anything else is checked (StateError naming what is wrong)."""
    n = model.n
    if all(type(x) is np.ndarray and x.shape == (n,) and x.dtype == np.float64 for x in (q, qd, qdd)):
        floats = (q.tolist(), qd.tolist(), qdd.tolist())
        if all(map(math.isfinite, floats[0] + floats[1] + floats[2])):
            return floats, None
    q, qd, qdd = _checked(model, q, qd, qdd)
    if q.ndim == 2:
        return None, (q, qd, qdd)
    return (q.tolist(), qd.tolist(), qdd.tolist()), None
