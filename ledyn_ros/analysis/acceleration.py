"""q̈ of recorded joint states, offline: non-causal estimates centred on each sample.

Offline the samples after a state are known, so its acceleration need not lag like the node's
causal estimate (the backward difference of q̇ over the last two stamps: first-order, error
≈ dt/2 · |q⃛|, and it amplifies velocity noise by √2/dt). Every method here fits, to the W samples
centred on sample k (on their actual stamps: jitter and dropped messages are no error), a
polynomial of degree 2 by least squares, and takes its derivative at t_k:

- ``central`` (W = 3): the parabola through the three samples; for q̇ its slope at t_k is the
  central difference on non-uniform stamps, second-order accurate (error ≈ dt²/6 · |q⁽⁴⁾|);
- ``savgol`` (W odd ≥ 5, default 11): Savitzky–Golay on the actual stamps; trades a bias of
  order (W·dt)² · |q⁽⁴⁾| for noise reduced by about (W³/12)^½ against ``central``;
- ``backward``: the node's causal estimate (``pipeline.acceleration.AccelerationEstimator``, the
  one causal estimator, without its low-pass here), for comparison.

From q̇ (the JointState velocity) q̈ is the first derivative of the fit; when the velocity is not
recorded, q̇ and q̈ are the first and second derivatives of the fit of q. The first and last
W//2 samples of a run (and of every stretch between gaps) have no centred window: they get no
estimate and are counted, never guessed.
"""
from __future__ import annotations

import numpy as np

METHODS = ("central", "savgol", "backward")
DEFAULT_WINDOW = {"central": 3, "savgol": 11, "backward": 2}


def window_of(method: str, window: int | None = None) -> int:
    """The number of samples a method looks at (checked); raises ValueError naming the problem."""
    if method not in METHODS:
        raise ValueError(f"unknown q̈ method {method!r}, expected one of {METHODS}")
    if method != "savgol":
        if window not in (None, DEFAULT_WINDOW[method]):
            raise ValueError(f"the {method} estimate has a fixed window of {DEFAULT_WINDOW[method]}")
        return DEFAULT_WINDOW[method]
    w = DEFAULT_WINDOW["savgol"] if window is None else int(window)
    if w < 5 or w % 2 == 0:
        raise ValueError(f"the savgol window must be odd and >= 5, got {window}")
    return w


def lookahead(method: str, window: int | None = None) -> int:
    """Samples after k the estimate at k needs (0 for the causal one)."""
    return 0 if method == "backward" else window_of(method, window) // 2


def lookbehind(method: str, window: int | None = None) -> int:
    """Samples before k the estimate at k needs."""
    return 1 if method == "backward" else window_of(method, window) // 2


def estimate(t_ns, q, qd=None, method: str = "central", window: int | None = None):
    """(q̇, q̈) at samples ``lookbehind .. N - lookahead`` of one gap-free stretch.

    ``t_ns`` (N,) increasing integer stamps, ``q`` (N, n), ``qd`` (N, n) or None (not recorded).
    Returns arrays of N - lookbehind - lookahead rows: the q̇ used (recorded, or the fit's) and q̈.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    q = np.asarray(q, dtype=float)
    w = window_of(method, window)
    before, after = lookbehind(method, window), lookahead(method, window)
    N = len(t)
    if N < before + after + 1:
        n = q.shape[1]
        return np.empty((0, n)), np.empty((0, n))
    if method == "backward":
        if qd is None:
            raise ValueError("the backward (node's) estimate needs recorded velocities")
        from ..pipeline.acceleration import AccelerationEstimator
        qd = np.asarray(qd, dtype=float)
        est = AccelerationEstimator(qd.shape[1])
        qdd = [est.update(int(tk), row)[0] for tk, row in zip(t.tolist(), qd)]
        return qd[1:], np.array(qdd[1:]).reshape(N - 1, qd.shape[1])
    h = w // 2
    centres = np.arange(h, N - h)
    offsets = np.arange(-h, h + 1)
    idx = centres[:, None] + offsets[None, :]                       # (M, W)
    tau = (t[idx] - t[centres][:, None]) * 1e-9                     # seconds from the centre
    scale = np.max(np.abs(tau), axis=1)                             # > 0: stamps increase
    s = tau / scale[:, None]
    V = np.stack([np.ones_like(s), s, s * s], axis=2)               # (M, W, 3)
    A = np.einsum("mwi,mwj->mij", V, V)
    if qd is None:
        coef = np.linalg.solve(A, np.einsum("mwi,mwn->min", V, q[idx]))     # (M, 3, n)
        qd_fit = coef[:, 1] / scale[:, None]
        qdd = 2.0 * coef[:, 2] / (scale * scale)[:, None]
        return qd_fit, qdd
    qd = np.asarray(qd, dtype=float)
    coef = np.linalg.solve(A, np.einsum("mwi,mwn->min", V, qd[idx]))
    return qd[centres], coef[:, 1] / scale[:, None]
