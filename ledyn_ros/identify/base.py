"""Base parameters: the identifiable linear combinations of the standard parameters.

    from ledyn_ros.identify.base import base_parameters
    bp = base_parameters(reg)          # reg: a regressor.Regressor
    bp.rank, bp.rank_inertial          # all columns; the inertial ones alone (36 for a UR arm)
    Yb = bp.reduce(Y)                  # (..., rank): the base regressor, Y π = Yb (K π)
    print(bp.describe())               # "β_1 = shoulder_link.izz + 1·upper_arm_link.iyy + ..."

The regressor Y(q, q̇, q̈) has linearly dependent columns whatever the motion: a body's parameters
that never move any joint force (the first link's mass of a vertical first axis), and parameters
that only ever act together (a link's mass and the next link's inertia through the joint between
them). Over ``states`` random states (fixed seed, within the joint limits where they are finite)
the stacked W = [Y(s_1); …; Y(s_N)] is factored by QR with column pivoting (scipy.linalg.qr,
pivoting=True): W P = Q R. Its numerical rank r is the number of |R_kk| above
``tol``·|R_11| (default ``TOL``). The first r pivoted columns are independent; they are kept in
the regressor's own order (``base``), the others (``dependent``) are written in their terms by
least squares, W_d = W_b B, so

    W π = W_b (π_b + B π_d) = W_b K π,        K = [1 | B] (columns put back in order)

and β = K π are the base parameters: ``describe()`` prints each as its combination. Zero columns
(parameters that never act) are in ``dependent`` with a zero column of B. The numbers in B are
exact in the kinematics (products of link lengths), so they are rounded at ``ZERO`` (relative
entries below that are 0).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

TOL = 1e-8          # relative to |R_11|: the diagonal of R drops by ~1e-13 at a dependent column
ZERO = 1e-9         # entries of B below this are rounding
ZERO_COLUMN = 1e-12  # a column whose norm is below this times the largest one's is zero
STATES = 200        # random states: enough rows (N·n) for any arm here, ≥ 5× the parameters
SEED = 20190425     # a fixed seed: the same base every run


@dataclass(frozen=True)
class BaseParameters:
    names: tuple            # the standard parameters' names (the regressor's columns)
    base: np.ndarray        # indices of the independent columns, ascending
    dependent: np.ndarray   # indices of the others, ascending
    B: np.ndarray           # (len(base), len(dependent)): W_d = W_b B
    K: np.ndarray           # (rank, p): β = K π
    rank_inertial: int      # the rank of the inertial columns alone
    n_inertial: int         # the number of inertial columns
    diag: np.ndarray        # |R_kk| / |R_11| of the pivoted QR (the rank's evidence)

    @property
    def rank(self) -> int:
        return len(self.base)

    @property
    def base_names(self) -> tuple:
        return tuple(self.names[i] for i in self.base)

    def reduce(self, Y) -> np.ndarray:
        """The base regressor Y_b = Y[..., base] (so Y π = Y_b K π)."""
        return np.asarray(Y)[..., self.base]

    def of(self, pi) -> np.ndarray:
        """β = K π of a standard parameter vector."""
        return self.K @ np.asarray(pi, dtype=float)

    def combination(self, k: int) -> list:
        """[(coefficient, name), ...] of base parameter k (its own column first, coefficient 1)."""
        out = [(1.0, self.names[self.base[k]])]
        for d, col in enumerate(self.dependent):
            c = self.B[k, d]
            if c != 0.0:
                out.append((float(c), self.names[col]))
        return out

    def describe(self, values=None) -> str:
        """One line per base parameter: its combination of standard parameters, with its value if
        ``values`` (β) are given."""
        lines = []
        for k in range(self.rank):
            terms = self.combination(k)
            text = terms[0][1] + "".join(f" {'+' if c > 0 else '-'} {abs(c):.6g}·{nm}" for c, nm in terms[1:])
            val = "" if values is None else f" = {values[k]:.6g}"
            lines.append(f"β{k + 1:<3d} {text}{val}")
        unident = [self.names[c] for d, c in enumerate(self.dependent) if not np.any(self.B[:, d])]
        if unident:
            lines.append(f"never act on any joint force ({len(unident)}): " + ", ".join(unident))
        return "\n".join(lines)

    def to_json(self) -> list:
        return [{"name": f"beta_{k + 1}", "terms": [[c, nm] for c, nm in self.combination(k)]}
                for k in range(self.rank)]


def random_states(model, N: int = STATES, seed: int = SEED):
    """(q, q̇, q̈) (N, n): q uniform within the joint limits (±π where a limit is infinite), q̇ and
    q̈ uniform in ±2 and ±5 (rad/s, rad/s²)."""
    rng = np.random.default_rng(seed)
    n = model.n
    lo = np.array([model.joints[i].lower for i in model.coordinates])
    hi = np.array([model.joints[i].upper for i in model.coordinates])
    lo = np.where(np.isfinite(lo), lo, -np.pi)
    hi = np.where(np.isfinite(hi), hi, np.pi)
    hi = np.where(hi > lo, hi, lo + 1e-6)
    q = lo + (hi - lo) * rng.random((N, n))
    qd = rng.uniform(-2.0, 2.0, (N, n))
    qdd = rng.uniform(-5.0, 5.0, (N, n))
    return q, qd, qdd


def _rank(R, tol):
    d = np.abs(np.diag(R))
    if d.size == 0 or d[0] == 0.0:
        return 0, np.zeros(d.size)
    rel = d / d[0]
    return int(np.sum(rel > tol)), rel


def base_of_matrix(W, names, n_inertial: int, tol: float = TOL) -> BaseParameters:
    """The base parameters of a stacked regressor W (rows, p) (see the module docstring)."""
    W = np.asarray(W, dtype=float)
    p = W.shape[1]
    scale = np.linalg.norm(W, axis=0)
    # a column of rounding (a parameter that acts through cos(π/2) = 6e-17 only) is a zero column:
    # scaled to unit norm it would look independent
    W = np.where(scale > ZERO_COLUMN * scale.max(initial=0.0), W, 0.0)
    scale[scale <= ZERO_COLUMN * scale.max(initial=0.0)] = 1.0
    Ws = W / scale                        # column scaling: the rank does not depend on the units
    _, R, piv = scipy.linalg.qr(Ws, mode="economic", pivoting=True)
    r, diag = _rank(R, tol)
    base = np.sort(piv[:r])
    dependent = np.sort(piv[r:])
    if dependent.size:
        B, *_ = np.linalg.lstsq(W[:, base], W[:, dependent], rcond=None)
        big = np.abs(B) * (scale[base][:, None] / scale[dependent][None, :])
        B[big < ZERO] = 0.0
    else:
        B = np.zeros((r, 0))
    K = np.zeros((r, p))
    K[np.arange(r), base] = 1.0
    K[:, dependent] = B
    if n_inertial:
        _, Ri, _ = scipy.linalg.qr(Ws[:, :n_inertial], mode="economic", pivoting=True)
        ri, _ = _rank(Ri, tol)
    else:
        ri = 0
    return BaseParameters(tuple(names), base, dependent, B, K, ri, n_inertial, diag)


def base_parameters(reg, N: int = STATES, seed: int = SEED, tol: float = TOL) -> BaseParameters:
    """The base parameters of regressor ``reg`` from N random states (fixed seed: deterministic)."""
    q, qd, qdd = random_states(reg.model, N, seed)
    W = reg.matrix(q, qd, qdd).reshape(-1, reg.p)
    return base_of_matrix(W, reg.names, reg.n_inertial, tol)
