"""Every column of the report's Tables 2-4 against the form an exact column must have.

At the operating points (q fixed, q̇_i = q̈_i = v) joint i's force of eq. (2) is
f2 = d·v + c·v² + g: the inertial part D(q)q̈ is linear in v, the Coriolis/centripetal part
quadratic, gravity constant. So the error of §4.2 is

    E(v) = 100·v²·|c| / |d·v + c·v² + g|

and, since scaling (d, c, g) together leaves E alone, two numbers per column, d/c and g/c, decide
it. A published column that fits this form closely was computed from some such force; the fitted
g/c says how much gravity that force carried.

The fit is least squares on the relative residual of the force |d·v + v² + g| that each published
point implies (c = 1): given the force's sign at each v (a parabola opening upwards, so negative in
at most one run of consecutive points), that is linear in (d, g); every sign pattern is solved in
closed form and the one whose E(v) is nearest the column (rms of fitted/published − 1) is kept.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import paper


@dataclass(frozen=True)
class ColumnFit:
    d: float               # d/c: inertial over Coriolis coefficient
    g: float               # g/c: gravity over Coriolis coefficient
    rms: float             # rms of fitted/published − 1 over the column's points

    def error(self, v) -> np.ndarray:
        v = np.asarray(v, dtype=float)
        return 100.0 * v ** 2 / np.abs(self.d * v + v ** 2 + self.g)

    def gravity_share(self, v: float) -> float:
        """|g| against the three parts' magnitudes at speed v: 0 for no gravity, 1 for all gravity."""
        return abs(self.g) / (abs(self.d * v) + v ** 2 + abs(self.g))


def fit_column(v, e) -> ColumnFit:
    """The (d/c, g/c) whose E(v) is nearest to ``e`` in relative terms (all ``e`` > 0)."""
    v, e = np.asarray(v, dtype=float), np.asarray(e, dtype=float)
    if v.shape != e.shape or v.ndim != 1 or len(v) < 3 or not np.all(e > 0) or not np.all(np.isfinite(e)):
        raise ValueError("need three or more finite, positive errors, one per speed")
    order = np.argsort(v)
    v, e = v[order], e[order]
    n = len(v)
    mag = 100.0 * v ** 2 / e                     # |d v + v² + g| that each point asks for
    best = None
    for lo in range(n + 1):                      # points lo..hi-1 negative, the rest positive
        for hi in range(lo, n + 1):
            if lo == hi and lo > 0:
                continue                         # the all-positive pattern once
            s = np.ones(n)
            s[lo:hi] = -1.0
            A = np.stack([v, np.ones(n)], axis=1) / mag[:, None]
            b = (s * mag - v ** 2) / mag
            (d, g), *_ = np.linalg.lstsq(A, b, rcond=None)
            fit = ColumnFit(float(d), float(g), 0.0)
            with np.errstate(divide="ignore", invalid="ignore"):
                rel = fit.error(v) / e - 1.0
            rms = float(np.sqrt(np.mean(rel ** 2))) if np.all(np.isfinite(rel)) else np.inf
            if best is None or rms < best.rms:
                best = ColumnFit(fit.d, fit.g, rms)
    return best


def fit_table_columns(rows) -> dict[tuple[int, str, int], ColumnFit]:
    """Fit every (table, arm, joint) column of ``rows`` (published or computed)."""
    out = {}
    for table in paper.LOADS_BY_TABLE:
        for arm in sorted({r["arm"] for r in rows}):
            col = sorted((r for r in rows if r["table"] == table and r["arm"] == arm), key=lambda r: r["v"])
            if not col:
                continue
            for i in range(1, 7):
                out[(table, arm, i)] = fit_column([r["v"] for r in col], [r[f"E{i}"] for r in col])
    return out


def growing_columns(rows) -> dict[str, int]:
    """Per arm, how many (table, joint) columns grow strictly with v."""
    out: dict[str, int] = {}
    for table in paper.LOADS_BY_TABLE:
        for arm in sorted({r["arm"] for r in rows}):
            col = sorted((r for r in rows if r["table"] == table and r["arm"] == arm), key=lambda r: r["v"])
            for i in range(1, 7):
                e = np.array([r[f"E{i}"] for r in col])
                out[arm] = out.get(arm, 0) + int(len(e) > 1 and np.all(np.diff(e) > 0))
    return out
