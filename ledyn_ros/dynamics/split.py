"""The one public call: the joint forces of eq. (2) split into their three parts."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import StateError
from .lagrange_euler import le_split
from .newton_euler import ne_split, ne_split_scalar, ne_total, ne_total_scalar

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
        flat = _single_state(model, q, qd, qdd)
        if flat is not None:                      # one state: the fast path, floats all the way
            res = ne_split_scalar(model, flat)
            return TorqueSplit(res[0], res[1], res[2], res[3])
    q, qd, qdd = (as_state(model, nm, x) for nm, x in (("q", q), ("qd", qd), ("qdd", qdd)))
    if not (q.shape == qd.shape == qdd.shape):
        raise StateError(f"q, qd and qdd must have the same shape, got {q.shape}, {qd.shape}, "
                         f"{qdd.shape}", field="qd" if q.shape != qd.shape else "qdd")
    if method == "ne":
        return TorqueSplit(*ne_split(model, q, qd, qdd))
    if method == "le":
        inertial, coriolis, gravity = le_split(model, q, qd, qdd)
        return TorqueSplit(inertial, coriolis, gravity, inertial + coriolis + gravity)
    raise ValueError(f"method must be one of {METHODS}, got {method!r}")


def inverse_dynamics(model, q, qd, qdd) -> np.ndarray:
    """The total F = D(q)q̈ + C(q, q̇) + G(q) of eq. (2) alone, for one state (n,) or a batch (N, n),
    by the plain recursive Newton-Euler pass: about 60 % of the operations of ``split_torques``,
    for a caller that needs the total first (the node publishes it before the parts)."""
    flat = _single_state(model, q, qd, qdd)
    if flat is not None:
        return np.array(ne_total_scalar(model, flat))
    q, qd, qdd = (as_state(model, nm, x) for nm, x in (("q", q), ("qd", qd), ("qdd", qdd)))
    if not (q.shape == qd.shape == qdd.shape):
        raise StateError(f"q, qd and qdd must have the same shape, got {q.shape}, {qd.shape}, "
                         f"{qdd.shape}", field="qd" if q.shape != qd.shape else "qdd")
    return ne_total(model, q, qd, qdd)


def _single_state(model, q, qd, qdd):
    """[q..., qd..., qdd...] as floats if all three are finite 1-D float arrays of length n, else
    None (the general path then validates and says what is wrong)."""
    n = model.n
    out = []
    for x in (q, qd, qdd):
        if type(x) is not np.ndarray or x.shape != (n,) or x.dtype != np.float64:
            return None
        out += x.tolist()
    if not all(map(math.isfinite, out)):
        return None
    return out
