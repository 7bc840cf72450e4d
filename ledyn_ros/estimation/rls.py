"""The payload estimator's fit: recursive least squares with exponential forgetting on τ_payload =
Y·π, kept in information form (R, b; θ = R⁻¹b) with a leak to a weak prior, so that directions
the motion does not excite neither wind up nor drift. Each joint is weighted by its residual
variance, each residual by a Huber weight on its normalised innovation. :meth:`InformationFit.body`
is what may be published: mass and COM as fitted, the inertia shrunk toward a point mass at the COM
where the data do not determine it (the information R restricted to the inertia), then projected to
a physically consistent body. Plain numpy, ROS-free."""
from __future__ import annotations

import math

import numpy as np

from .body import PARAMETERS, consistent

HUBER_K = 3.0            # σ: the fit's Huber threshold on a normalised residual
P = len(PARAMETERS)


def point_mass_inertia(m: float, h) -> np.ndarray:
    """The inertia part of π (about the frame origin; ixx, iyy, izz, ixy, ixz, iyz) of a point mass
    ``m`` at COM h / m: m(|c|²·1 − c cᵀ) = (|h|²·1 − h hᵀ) / m; zeros without mass."""
    if not m > 1e-9:
        return np.zeros(6)
    h = np.asarray(h, dtype=float)
    I = (np.dot(h, h) * np.eye(3) - np.outer(h, h)) / m
    return np.array([I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])


class InformationFit:
    """π fitted to (Y, r) blocks. ``prior``: the prior's information (10×10, diagonal), mean zero;
    ``forgetting_time``: the time constant (s) of the exponential forgetting."""

    def __init__(self, prior: np.ndarray, forgetting_time: float):
        self.prior = prior
        self.forgetting_time = float(forgetting_time)
        self.last_Y = np.zeros((1, 1, P))
        self.reset()

    def reset(self):
        self.R = self.prior.copy()
        self.b = np.zeros(P)
        self.theta = np.zeros(P)
        self.cov = np.linalg.inv(self.R)
        self.t = None                              # stamp the information is as of
        self.time = 0.0                            # s of data fitted since the reset

    def span(self, t_end: int) -> float:
        """s from the fit's last stamp to ``t_end`` (0 before the first block)."""
        return 0.0 if self.t is None else max((int(t_end) - self.t) * 1e-9, 0.0)

    def innovations(self, Y, r, var):
        """What the fit leaves of r, (N, n), and its predicted variance: the measured noise ``var``
        (n,) plus the fit's own uncertainty along each Y (the RLS innovation variance)."""
        e = r - Y @ self.theta
        pred = var[None, :] + ((Y @ self.cov) * Y).sum(axis=2)
        return e, pred

    def update(self, t_ns, Y, r, var, e=None, pred=None) -> bool:
        """Fold the states at stamps ``t_ns`` (N,) in: regressors Y (N, n, 10), residuals r (N, n), each
        joint weighted by 1 / ``var``; ``e``, ``pred``: :meth:`innovations` of these, if already known.
        False (and the fit reset) if the information lost its positive definiteness (it cannot, with
        the prior in it)."""
        if e is None:
            e, pred = self.innovations(Y, r, var)
        t_end = int(t_ns[-1])
        if self.t is None:
            self.t = int(t_ns[0])
        span = self.span(t_end)
        lam = math.exp(-span / self.forgetting_time)
        decay = np.exp(-(t_end - np.asarray(t_ns)) * 1e-9 / self.forgetting_time)   # each state's weight now
        # Huber weights on the normalised innovation: beyond 3 σ a residual counts as 3 σ, so an
        # outlier (a torque spike) pulls the fit no more than a large honest residual
        z = np.abs(e) / np.sqrt(pred)
        robust = np.where(z <= HUBER_K, 1.0, HUBER_K / np.maximum(z, 1e-300))
        Yw = (Y * ((robust / var[None, :]) * decay[:, None])[:, :, None]).reshape(-1, P)
        self.R = lam * self.R + Yw.T @ Y.reshape(-1, P) + (1.0 - lam) * self.prior
        self.b = lam * self.b + Yw.T @ r.reshape(-1)
        self.t = t_end
        self.time += span
        try:
            L = np.linalg.cholesky(self.R)
        except np.linalg.LinAlgError:
            self.reset()
            return False
        Linv = np.linalg.inv(L)
        self.cov = Linv.T @ Linv
        self.theta = self.cov @ self.b
        self.last_Y = Y
        return True

    # ---- what the fit knows ------------------------------------------------------------------
    def sigmas(self) -> tuple[float, float]:
        """(σ of the mass, largest σ of the COM's coordinates; inf without mass)."""
        sm = math.sqrt(max(self.cov[0, 0], 0.0))
        m = self.theta[0]
        if m <= 1e-6:
            return sm, math.inf
        c = self.theta[1:4] / m
        G = np.hstack((-c[:, None] / m, np.eye(3) / m))     # ∂c/∂(m, h)
        C = G @ self.cov[:4, :4] @ G.T
        return sm, math.sqrt(max(float(np.max(np.diag(C))), 0.0))

    def converged(self, cfg) -> bool:
        """σ(m) within max(sigma_mass, sigma_mass_rel·m) and, with a payload, σ(COM) within
        max(sigma_com, sigma_moment / m) (``cfg``: an EstimatorConfig)."""
        m = float(self.theta[0])
        sm, sc = self.sigmas()
        if sm > max(cfg.sigma_mass, cfg.sigma_mass_rel * abs(m)):
            return False
        return m < cfg.min_mass or sc <= max(cfg.sigma_com, cfg.sigma_moment / m)

    def torque_sigma(self, Y=None) -> float:
        """The σ (N·m, RMS over the joints and the states of Y, default the last block's) of the
        payload's torques as the fit knows them: √ mean diag(Y Cov Yᵀ), the inertia too."""
        Y = self.last_Y if Y is None else Y
        return math.sqrt(max(float(((Y @ self.cov) * Y).sum()) / (Y.shape[0] * Y.shape[1]), 0.0))

    def shrunk(self, inertia_radius: float) -> np.ndarray:
        """π with m and h as fitted and the inertia (about the frame origin) the posterior mean given
        them, under a prior centred on a point mass at the COM with σ m·``inertia_radius``² on each
        entry: Ī = (R_II + Λ)⁻¹ (R_II Ī_fit + Λ Ī_point), R_II the fit's information on the inertia,
        Λ = 1/σ². A direction the data determine (information ≫ Λ) keeps the data's value; one the
        motion hardly excites goes to the point mass's. ``inertia_radius`` 0: the fit as it is."""
        th = self.theta.copy()
        m = float(th[0])
        if m > 1e-9 and inertia_radius > 0:
            sigma = m * inertia_radius ** 2
            lam = np.eye(6) / (sigma * sigma)
            R_II = self.R[4:, 4:]
            th[4:] = np.linalg.solve(R_II + lam, R_II @ th[4:] + lam @ point_mass_inertia(m, th[1:4]))
        return th

    def body(self, inertia_radius: float) -> np.ndarray:
        """π to publish: :meth:`shrunk`, projected to a physically consistent body
        (:func:`body.consistent`)."""
        return consistent(self.shrunk(inertia_radius))
