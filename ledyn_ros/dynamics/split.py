"""The one public call: the joint forces of eq. (2) split into their three parts."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import StateError
from .lagrange_euler import le_split
from .newton_euler import ne_split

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
    q, qd, qdd = (as_state(model, nm, x) for nm, x in (("q", q), ("qd", qd), ("qdd", qdd)))
    if not (q.shape == qd.shape == qdd.shape):
        raise StateError(f"q, qd and qdd must have the same shape, got {q.shape}, {qd.shape}, "
                         f"{qdd.shape}", field="qd" if q.shape != qd.shape else "qdd")
    if method == "ne":
        parts = ne_split(model, q, qd, qdd)
    elif method == "le":
        parts = le_split(model, q, qd, qdd)
    else:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    inertial, coriolis, gravity = parts
    return TorqueSplit(inertial, coriolis, gravity, inertial + coriolis + gravity)
