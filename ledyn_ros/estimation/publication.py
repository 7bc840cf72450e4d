"""When the payload estimator publishes: once the fit has converged (its σ within the limits, and
its mass and COM moving by no more than those limits, for ``settle_time`` s) and no change is in
question; after that only on a new payload, when the held estimate moves beyond the
hysteresis (``republish_mass`` / ``republish_com`` and 3 σ), or as a refinement (the torque σ
halved and the torques moved by more than the old σ). An empty hand (below ``min_mass``; a payload
held is let go below half of it) is published as mass 0, once. Plain numpy, ROS-free."""
from __future__ import annotations

import math

import numpy as np

from .body import Estimate, pi_from_body

IDLE, CONVERGING, HOLDING = "idle", "converging", "holding"


class PublicationPolicy:
    """``cfg``: the EstimatorConfig. ``published_estimate`` (the last message's Estimate or None),
    ``published`` (count), ``converged_since`` (stamp the fit has been converged from, or None)."""

    def __init__(self, cfg):
        self.cfg = cfg
        self.published_estimate: Estimate | None = None
        self.published = 0
        self.converged_since = None
        self._anchor = None            # the fit's (m, h) when the settle window began
        self._pi = None
        self._sigma = math.inf

    def decide(self, fit, state: str, t_ns: int, suspected: bool, estimate):
        """(the state now, the Estimate to publish or None) for ``fit`` (InformationFit) at ``t_ns``;
        ``estimate()`` gives the fit as a consistent body (an Estimate)."""
        cfg = self.cfg
        if suspected:                  # a change in question: the fit may already hold some of it; wait
            return state, None
        if not fit.converged(cfg):
            self.converged_since = None
            return state, None
        if self.converged_since is None or self._moved(fit):
            self.converged_since = t_ns
            self._anchor = fit.theta[:4].copy()
        if (t_ns - self.converged_since) * 1e-9 < cfg.settle_time:
            return state, None
        est = estimate()
        pub = self.published_estimate
        # hysteresis: a payload once held is let go only below half min_mass (or on a detected change)
        # the fit's own mass decides, as its convergence did (below min_mass no COM σ is asked for): a
        # fit of no mass whose first moment the projection turns into a light body far away (0.12 kg
        # at 1.2 m, seen live) is an empty hand, never a payload
        least = 0.5 * cfg.min_mass if state == HOLDING else cfg.min_mass
        holding = min(float(fit.theta[0]), est.mass) >= least and math.isfinite(est.sigma_com)
        state = HOLDING if holding else IDLE
        if not holding:
            if pub is not None and pub.empty:
                return state, None
            return state, self._publish(fit, Estimate(0.0, np.zeros(3), np.zeros((3, 3)), est.frame,
                                                      est.sigma_mass, est.sigma_com, t_ns))
        if pub is not None and not pub.empty:
            moved_m = abs(est.mass - pub.mass) > max(cfg.republish_mass * pub.mass, 3.0 * est.sigma_mass)
            moved_c = float(np.max(np.abs(est.com - pub.com))) > max(cfg.republish_com, 3.0 * est.sigma_com)
            if not (moved_m or moved_c or self._refined(fit, est)):
                return state, None
        return state, self._publish(fit, est)

    def _moved(self, fit) -> bool:
        """The fit has moved since the settle window began by more than the convergence limits
        (mass: max(sigma_mass, sigma_mass_rel·m, 3 σ); COM, with a payload: max(sigma_com,
        sigma_moment / m, 3 σ)): its σ may be small while the estimate still drifts (data from a
        tracking transient, which its noise model does not describe, being forgotten)."""
        cfg = self.cfg
        m0, m = float(self._anchor[0]), float(fit.theta[0])
        sm, sc = fit.sigmas()
        if abs(m - m0) > max(cfg.sigma_mass, cfg.sigma_mass_rel * abs(m), 3.0 * sm):
            return True
        if m < cfg.min_mass or m0 < cfg.min_mass:
            return False
        dc = float(np.max(np.abs(fit.theta[1:4] / m - self._anchor[1:4] / m0)))
        return dc > max(cfg.sigma_com, cfg.sigma_moment / m, 3.0 * sc)

    def _refined(self, fit, est: Estimate) -> bool:
        """A refinement worth publishing: the fit's torque σ is at most half what it was when the
        payload was published, and the new estimate moves the torques (RMS along the last block's
        states) by more than that earlier σ. Each refinement halves the σ, so they are few, then
        none (the σ of a forgetting fit levels off): a convergence, never an oscillation."""
        if fit.torque_sigma() > 0.5 * self._sigma:
            return False
        d = pi_from_body(est.mass, est.com, est.inertia) - self._pi
        return math.sqrt(float(np.mean((fit.last_Y @ d) ** 2))) > self._sigma

    def _publish(self, fit, est: Estimate) -> Estimate:
        self.published_estimate = est
        self.published += 1
        self._pi = pi_from_body(est.mass, est.com, est.inertia)
        self._sigma = fit.torque_sigma()
        return est
