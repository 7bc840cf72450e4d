"""What makes partial results merge exactly and in any order (issue 11): a result from part of a
bag merges with the others' into the result of the whole bag, bit for bit, whatever the split.

- **exact float sums** (``ExactSums``, ``exact_sums``, ``exact_ratio``): counts, histograms, min and
  max are exact already; float sums are kept as Python ints of value·2**1074 (every finite double
  is an integer multiple of 2**-1074, so these sums are exact integers) and rounded once,
  correctly, when a row is made;
- **first by order** (``first_by_order``, ``merge_sequences``, ``changes``): a "first value" keeps
  the one whose ``order`` key (bag index, first owned chunk; given by the caller) is the smallest;
- **the error histogram** (``HIST_*``, ``hist_index``, ``hist_quantile``, ``pack_hist``): 200 log
  bins per decade from 1e-6 % to 1e6 %, quantiles within ±0.6 % of the exact order statistic.

Used by the run analysis (``bag_tables``) and the states analysis (``states``) alike.
"""
from __future__ import annotations

import math

import numpy as np

HIST_LO, HIST_DECADES, HIST_PER_DECADE = -6.0, 12, 200
HIST_BINS = HIST_DECADES * HIST_PER_DECADE

EXACT_SHIFT = 1074             # value·2**1074 is an integer for every finite double
_E_OFFSET = 1073               # frexp exponents of finite nonzero doubles: -1073 … 1024
_E_CLASS = 16                  # exponents summed together (shifted into one integer)
_E_CLASSES = (1024 + _E_OFFSET) // _E_CLASS + 1
_ROWS = 1 << 19                # rows per pass: no int64 partial sum below can overflow


def exact_parts(x: np.ndarray, group: np.ndarray | None = None, groups: int = 1) -> tuple:
    """(hi, lo), int64 arrays (groups, n, classes): the exact column sums of the finite (N, n)
    array ``x`` (at most 2**19 rows) per group, in pieces that ``ExactSums`` turns into integers.

    x = M·2**(e-53) with M a 53-bit integer (``np.frexp``), split in a high (27-bit) and a low
    (26-bit) half; within a class of 16 exponents each half times 2**(e mod 16) fits 43 bits and
    is summed per (group, column, class) in int64 (``np.add.at``), exactly."""
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    N, n = x.shape
    if N > _ROWS:
        raise ValueError(f"exact_parts takes at most {_ROWS} rows, got {N}")
    g = np.zeros(N, np.int64) if group is None else np.asarray(group, np.int64)
    m, e = np.frexp(x)
    ei = e.astype(np.int64) + _E_OFFSET
    sub = (ei % _E_CLASS).ravel()
    M = (m * 2.0 ** 53).astype(np.int64).ravel()                      # exact: |M| < 2**53
    key = ((g[:, None] * n + np.arange(n)[None, :]) * _E_CLASSES + ei // _E_CLASS).ravel()
    hi = np.zeros(groups * n * _E_CLASSES, np.int64)
    lo = np.zeros(groups * n * _E_CLASSES, np.int64)
    np.add.at(hi, key, (M >> 26) << sub)
    np.add.at(lo, key, (M & ((1 << 26) - 1)) << sub)
    return hi.reshape(groups, n, _E_CLASSES), lo.reshape(groups, n, _E_CLASSES)


class ExactSums:
    """Exact running sums of n columns of floats: int64 pieces per exponent class while adding
    (vectorised), folded into Python ints of sum·2**1074 before they could overflow and whenever
    the value is read, merged or pickled."""

    def __init__(self, n: int):
        self.n = n
        self.ints = [0] * n
        self._hi = np.zeros((n, _E_CLASSES), np.int64)
        self._lo = np.zeros((n, _E_CLASSES), np.int64)
        self._rows = 0

    def add(self, x: np.ndarray) -> None:
        for r0 in range(0, len(x), _ROWS):
            part = x[r0:r0 + _ROWS]
            hi, lo = exact_parts(part)
            self.add_parts(hi[0], lo[0], len(part))

    def add_parts(self, hi: np.ndarray, lo: np.ndarray, rows: int) -> None:
        """Add ``exact_parts`` pieces (n, classes) of ``rows`` rows."""
        if self._rows + rows > _ROWS:         # below 2**19 rows of 43-bit terms: no int64 overflow
            self._fold()
        self._hi += hi
        self._lo += lo
        self._rows += rows

    def _fold(self) -> None:
        for k in np.flatnonzero(self._hi | self._lo).tolist():
            j, cls = divmod(k, _E_CLASSES)
            v = (int(self._hi.flat[k]) << 26) + int(self._lo.flat[k])
            shift = cls * _E_CLASS - _E_OFFSET - 53 + EXACT_SHIFT
            self.ints[j] += v << shift if shift >= 0 else v >> -shift    # exact: a multiple there
        self._hi[:] = 0
        self._lo[:] = 0
        self._rows = 0

    def values(self) -> list[int]:
        """The sums, each as the Python int sum·2**1074."""
        self._fold()
        return list(self.ints)

    def merged(self, other: "ExactSums") -> "ExactSums":
        out = ExactSums(self.n)
        out.ints = [a + b for a, b in zip(self.values(), other.values())]
        return out

    def __getstate__(self):
        return self.n, self.values()

    def __setstate__(self, state):
        self.__init__(state[0])
        self.ints = list(state[1])


def exact_sums(x: np.ndarray) -> list[int]:
    """The exact column sums of the finite (N, n) array ``x``, as Python ints of sum·2**1074."""
    x = np.asarray(x, dtype=float)
    acc = ExactSums(x.shape[1] if x.ndim == 2 else 1)
    acc.add(x if x.ndim == 2 else x[:, None])
    return acc.values()


def exact_ratio(total: int, count: int) -> float:
    """(total·2**-1074) / count, correctly rounded (Python's int division rounds correctly)."""
    return total / (count << EXACT_SHIFT)


def first_by_order(a, b):
    """Of two (order, value) pairs (value None: absent), the present one with the smaller order;
    on equal orders the smaller ``repr`` of the value, so that the choice never depends on the
    merge order."""
    if a is None or a[1] is None:
        return b
    if b is None or b[1] is None:
        return a
    return min(a, b, key=lambda p: (p[0], repr(p[1])))


def merge_sequences(a: tuple, b: tuple) -> tuple:
    """Two sequences of (key, item), each sorted by key, as one sorted by key (a stable union)."""
    return tuple(sorted(a + b, key=lambda p: p[0]))


def changes(seq) -> list:
    """The items of a (key, item) sequence in key order, each run of equal items once (the payload
    masses in the order they were sent, each change once)."""
    out: list = []
    for _, x in seq:
        if not out or out[-1] != x:
            out.append(x)
    return out


def same_fields(a, b, *names) -> None:
    """Raise ValueError unless ``a`` and ``b`` agree on the attributes ``names`` (what two results
    must share to merge)."""
    for nm in names:
        if getattr(a, nm) != getattr(b, nm):
            raise ValueError(f"cannot merge results of different {nm}: {getattr(a, nm)!r} and "
                             f"{getattr(b, nm)!r}")


def sum_counts(a: dict, b: dict) -> dict:
    """Two counters by key, added (keys sorted)."""
    return {k: a.get(k, 0) + b.get(k, 0) for k in sorted(set(a) | set(b))}


def pack_hist(h: np.ndarray) -> tuple:
    """A histogram as it is pickled (a part's result travels from a worker): its nonzero cells,
    positions and counts in the smallest integer types that hold them."""
    nz = np.flatnonzero(h)
    vals = h.ravel()[nz]
    small = np.uint16 if vals.size == 0 or vals.max() < 2 ** 16 else np.uint32 if vals.max() < 2 ** 32 else np.int64
    return h.shape, nz.astype(np.uint16 if h.size <= 2 ** 16 else np.uint32), vals.astype(small)


def unpack_hist(packed) -> np.ndarray:
    shape, nz, vals = packed
    h = np.zeros(shape, np.int64)
    h.ravel()[nz.astype(np.int64)] = vals
    return h


def hist_index(err: np.ndarray) -> np.ndarray:
    """The histogram cell of each error (%): 0 for 0 or below 1e-6 %, HIST_BINS + 1 above 1e6 % or inf."""
    with np.errstate(divide="ignore", invalid="ignore"):
        k = np.floor((np.log10(err) - HIST_LO) * HIST_PER_DECADE) + 1
    k = np.where(np.isfinite(k), k, np.where(err > 0, HIST_BINS + 1, 0))
    return np.clip(k, 0, HIST_BINS + 1).astype(np.int64)


def hist_quantile(hist_j: np.ndarray, count: int, emax: float, p: float) -> float:
    """The p-quantile of one joint's histogram of ``count`` errors (its cell's middle, at most ``emax``)."""
    rank = max(1, math.ceil(p * count))
    k = int(np.searchsorted(np.cumsum(hist_j), rank))
    if k <= 0:
        return 0.0 if emax <= 10 ** HIST_LO else 10 ** HIST_LO
    if k >= HIST_BINS + 1:
        return emax
    return min(emax, 10 ** (HIST_LO + (k - 0.5) / HIST_PER_DECADE))
