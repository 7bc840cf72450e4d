"""The report's measure of the Coriolis/centripetal forces' weight (§4.2), defined here once:

    Error_i = |(f2_i − f1_i) / f2_i| · 100 %,   f2 = inertial + coriolis + gravity (eq. 2),
                                                f1 = f2 − coriolis (the forces with it neglected)

i.e. |coriolis_i / total_i| · 100. Where f2 = 0 the ratio is undefined: the error is +inf if the
Coriolis part is not zero there, and 0 if both are zero — never NaN for finite input.

``coriolis_error_pct`` takes arrays of any shape (tables, bags, batches); ``coriolis_error_list``
is the same rule on one state given as float lists (the node's per-sample path, where numpy's
per-call cost on six elements is many times the arithmetic): the same operations in the same
order, so the two agree bit for bit.
"""
from __future__ import annotations

import math

import numpy as np


def coriolis_error_pct(split=None, *, coriolis=None, total=None) -> np.ndarray:
    """|(f2 − f1)/f2|·100 = |coriolis/total|·100 per joint (§4.2), from a TorqueSplit or from the
    ``coriolis`` and ``total`` arrays; any shape."""
    if split is not None:
        coriolis, total = split.coriolis, split.total
    c = np.abs(np.asarray(coriolis, dtype=float))
    f2 = np.abs(np.asarray(total, dtype=float))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(f2 > 0, 100.0 * c / np.where(f2 > 0, f2, 1.0), np.where(c > 0, np.inf, 0.0))


def coriolis_error_list(coriolis, total) -> list:
    """:func:`coriolis_error_pct` of one state given as float sequences, as a list of floats."""
    return [100.0 * abs(c) / abs(f2) if f2 != 0.0 else (0.0 if c == 0.0 else math.inf)
            for c, f2 in zip(coriolis, total)]
