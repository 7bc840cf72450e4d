"""The payload estimator's change detection: an alarm, then a confirmation.

Alarm: a one-sided CUSUM (Page 1954) of each state's residual energy normalised by its predicted
variance (1 without change): the excess over 1 + ``cusum_drift`` must sum to ``cusum_threshold``
(one state adds at most ``cusum_clip``). A residual that grows is not yet a new payload: the arm's
own tracking transient after a pick-up, or q̈ errors in fast motion, raise it too. So an alarm
starts a *challenger*, a fresh fit from the alarm on, run beside the fit in force (the incumbent,
which goes on as if nothing happened). The change is confirmed only when, over the last
``confirm_window`` s, the challenger predicts the residual (each block before it is folded in, so
out of sample) with at most ``confirm_ratio`` of the incumbent's energy, *and* it is a different
payload: its mass differs by more than max(``change_mass``, 3 σ) or its first moment m·c by more
than max(``change_moment``, 3 σ). A challenger not confirmed within ``confirm_time`` s is dismissed:
no change, the incumbent was right, and the residual it saw meanwhile is taken into the noise
estimate (the residual rose without a payload change). Plain numpy, ROS-free."""
from __future__ import annotations

import math

import numpy as np


def lindley(x, g0: float) -> np.ndarray:
    """g_k = max(0, g_{k−1} + x_k) from g_0 for every k at once: the partial sums less their running
    minimum (and 0)."""
    T = g0 + np.cumsum(x)
    return T - np.minimum(np.minimum.accumulate(T), 0.0)


def differs(a, b, cfg) -> bool:
    """Fits ``a`` and ``b`` (InformationFit) hold different payloads: the masses apart by more than
    max(change_mass, 3 σ) or a coordinate of m·c by more than max(change_moment, 3 σ)."""
    d = a.theta[:4] - b.theta[:4]
    var = np.maximum(np.diag(a.cov)[:4], 0.0) + np.maximum(np.diag(b.cov)[:4], 0.0)
    floor = np.array([cfg.change_mass] + [cfg.change_moment] * 3)
    return bool(np.any(np.abs(d) > np.maximum(floor, 3.0 * np.sqrt(var))))


class ChangeDetector:
    """See the module docstring. ``new_fit()``: a fresh InformationFit (the challenger's);
    ``cfg``: the EstimatorConfig. ``alarms``, ``dismissed``: counts; ``suspected``: a change is in
    question (an alarm pending or a challenger running): nothing new is published then;
    ``unexplained``: set on a dismissal, for the noise estimate to take (and clear)."""

    def __init__(self, cfg, new_fit):
        self.cfg = cfg
        self._new_fit = new_fit
        self.alarms = self.dismissed = 0
        self.last_alarm_ns = None
        self.unexplained = None             # (mean e² per joint, s) of the last dismissed challenge
        self.reset()

    def reset(self):
        self.cusum = 0.0
        self.challenger = None
        self._since = None                  # stamp of the challenger's alarm
        self._scores = []                   # [(stamp, challenger's energy, incumbent's)] per block
        self._sq = None                     # incumbent's e² per joint summed while challenged ...
        self._count = 0                     # ... over this many states

    @property
    def suspected(self) -> bool:
        return self.cusum > 0.0 or self.challenger is not None

    def step(self, t_ns, Y, r, e, pred, var, armed: bool, incumbent):
        """One block: ``e``, ``pred`` the incumbent's innovations and their predicted variance,
        ``var`` the noise variance per joint, ``armed``: the CUSUM may raise an alarm. Returns
        (stamp of a confirmed change or None, the challenger then (the fit to go on with),
        a mask of the states that are quiet: no change in question, for the noise estimate)."""
        cfg = self.cfg
        quiet = np.ones(len(t_ns), dtype=bool)
        start = 0
        if self.challenger is None:
            if not armed:
                return None, None, quiet
            stat = np.minimum((e * e / pred).sum(axis=1) / e.shape[1], cfg.cusum_clip)
            g = lindley(stat - 1.0 - cfg.cusum_drift, self.cusum)
            quiet = g == 0.0
            alarm = np.flatnonzero(g > cfg.cusum_threshold)
            if not len(alarm):
                self.cusum = float(g[-1])
                return None, None, quiet
            start = int(alarm[0])
            self.alarms += 1
            self.last_alarm_ns = self._since = int(t_ns[start])
            self.challenger = self._new_fit()
            self._scores, self._sq, self._count = [], np.zeros(e.shape[1]), 0
            quiet[start:] = False
        else:
            quiet[:] = False
        ch = self.challenger
        t, Y, r, e_i = t_ns[start:], Y[start:], r[start:], e[start:]
        e_c, pred_c = ch.innovations(Y, r, var)
        t_end = int(t[-1])
        self._scores.append((t_end, float((e_c * e_c / var).sum()), float((e_i * e_i / var).sum())))
        self._sq += (e_i * e_i).sum(axis=0)
        self._count += len(t)
        ch.update(t, Y, r, var, e_c, pred_c)
        elapsed = (t_end - self._since) * 1e-9
        if elapsed >= cfg.confirm_window:
            recent = [s for s in self._scores if s[0] > t_end - cfg.confirm_window * 1e9]
            e_ch, e_inc = sum(s[1] for s in recent), sum(s[2] for s in recent)
            if e_ch <= cfg.confirm_ratio * e_inc and differs(ch, incumbent, cfg):
                self.reset()
                return t_end, ch, quiet
        if elapsed >= cfg.confirm_time:
            self.dismissed += 1
            self.unexplained = (self._sq / max(self._count, 1), elapsed)
            self.reset()
        return None, None, quiet



def blend_variance(var, mean_sq, span: float, noise_time: float, floor: float) -> np.ndarray:
    """The residual variance moved toward ``mean_sq`` as ``span`` s of exponential forgetting with time
    constant ``noise_time`` would, at least ``floor``²."""
    a = 1.0 - math.exp(-span / noise_time)
    return np.maximum((1.0 - a) * var + a * mean_sq, floor * floor)
