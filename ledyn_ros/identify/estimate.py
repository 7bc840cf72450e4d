"""Estimation from the normal equations: weighted least squares, then physically consistent parameters.

    from ledyn_ros.identify.estimate import estimate
    fit = estimate(sums_arrays, reg, bp, nominal, has_nominal)
    fit.beta, fit.beta_std          # base parameters (WLS) and their standard deviations
    fit.pi                          # standard parameters, every body physically consistent (SDP)
    fit.loss_ratio                  # consistent fit's weighted residual over the unconstrained one's

1. **Excitation.** The base normal matrix A = Σ_j Y_b,jᵀY_b,j of the data, scaled to unit diagonal,
   must have full rank: an eigenvalue below ``UNIDENTIFIABLE`` (relative) means a combination of
   base parameters that the motion does not move; it is refused (``IdentifyError``) naming the
   base parameters in that combination and the joints they act through. The condition number
   reported is cond(W_b) = (λ_max/λ_min)^½ of the unscaled A (the figure FIGAROH and the
   literature quote); a scaled one above ``POOR`` gives a warning.
2. **Weighted least squares.** Ordinary least squares first; the noise variance of joint j is its
   residual Σ(τ_j − Y_b,j β̂)² over its degrees of freedom (rows_j − p_b·rows_j/rows); then WLS with
   weights 1/σ_j²: β = (Σ_j Y_b,jᵀY_b,j/σ_j²)⁻¹ Σ_j Y_b,jᵀτ_j/σ_j², covariance the inverse of
   that matrix (standard deviations ``beta_std``).
3. **Physical consistency** (Wensing, Kim & Slotine 2017, "Linear matrix inequalities for
   physically consistent inertial parameter identification", IEEE RA-L 3(1), Theorem 1/eq. 11):
   a body's parameters are those of a real mass distribution iff its 4×4 pseudo-inertia
   J = [[Σ, h], [hᵀ, m]] (Σ = ½tr(Ī)·1 − Ī; the report's ^lJ after its eq. 5, ``model.pseudo_inertia``)
   is positive (semi)definite. A semidefinite program (cvxpy, Clarabel) finds the standard
   parameters π minimising the WLS loss (Kπ − β)ᵀA_w(Kπ − β) subject to J_b(π_b) ⪰ ε·1 for every
   body and f_v, f_c ≥ 0, plus ``regularisation``·Σ_b ‖D(π_b − π_b,nominal)‖² where the
   description has nominal values (D scales inertias by a link length ``LENGTH`` so that the terms
   have one unit), towards zero mass where it has none: the data fix the base parameters, the
   regulariser only picks among the standard parameters that give them.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .data import IdentifyError
from .regressor import PARAMS, pseudo_inertia_of

UNIDENTIFIABLE = 1e-10     # relative eigenvalue of the scaled base normal matrix
POOR = 1e6                 # scaled condition number above which excitation is poor
EPS_J = 1e-7               # J_b ⪰ EPS_J·1 (kg, kg·m²): strictly physical, robust to rounding in a file
LENGTH = 0.3               # m: the length scale of the regulariser's metric
REGULARISATION = 1e-5      # relative to the data term (normalised by its rows)

# the 16 entries of J as a linear map of π (PARAMS order)
_JMAP = np.stack([pseudo_inertia_of(np.eye(10)[k]).ravel() for k in range(10)], axis=1)   # (16, 10)


@dataclass
class Fit:
    beta: np.ndarray              # base parameters, WLS
    beta_std: np.ndarray
    beta_ols: np.ndarray
    sigma: np.ndarray             # noise std per joint (N·m)
    pi: np.ndarray                # standard parameters, physically consistent (SDP)
    pi_ls: np.ndarray | None      # the minimum-norm standard parameters of β (not consistent)
    condition_number: float       # cond(W_b), unscaled
    condition_scaled: float
    loss_unconstrained: float     # weighted SSE at β
    loss_constrained: float       # weighted SSE at K·π
    sdp_seconds: float = 0.0
    sdp_status: str = ""
    warnings: list = field(default_factory=list)
    min_eig_J: list = field(default_factory=list)

    @property
    def loss_ratio(self) -> float:
        return self.loss_constrained / self.loss_unconstrained if self.loss_unconstrained > 0 else 1.0


def base_normal(G, b, bp):
    """Per joint the base normal matrices and vectors: G_j[base, base], b_j[base]."""
    idx = bp.base
    return G[:, idx][:, :, idx], b[:, idx]


def sse(beta, Gb, bb, c) -> np.ndarray:
    """Σ(τ_j − Y_b,j β)² per joint, from the sums."""
    return np.maximum(c - 2.0 * bb @ beta + np.einsum("p,jpq,q->j", beta, Gb, beta), 0.0)


def excitation(A, bp, reg, names=None):
    """(cond unscaled, cond scaled, [unidentifiable combinations]) of a base normal matrix."""
    d = np.sqrt(np.maximum(np.diag(A), 0.0))
    dead = d <= 1e-300
    ds = np.where(dead, 1.0, d)
    As = A / np.outer(ds, ds)
    lam, V = np.linalg.eigh(As)
    top = max(lam[-1], 1e-300)
    bad = []
    for k in np.flatnonzero(lam < UNIDENTIFIABLE * top):
        v = np.abs(V[:, k])
        bad.append([int(i) for i in np.flatnonzero(v > 0.1 * v.max())])
    lam_u = np.linalg.eigvalsh(A)
    cond = float(np.sqrt(lam_u[-1] / lam_u[0])) if lam_u[0] > 0 else float("inf")
    cond_s = float(np.sqrt(top / lam[0])) if lam[0] > 0 else float("inf")
    return cond, cond_s, bad


def joints_of(bp, reg, base_index) -> list:
    """The coordinates a base parameter acts through (its columns' bodies' joints and their
    ancestors' coordinates, or its friction joint)."""
    model = reg.model
    out = set()
    for _, nm in bp.combination(base_index):
        col = reg.names.index(nm)
        if col >= reg.n_inertial:
            out.add(model.joint_names[(col - reg.n_inertial) // len(reg.friction)])
        else:
            body = col // 10
            j = body
            while j >= 0:
                mim = None if model.mimic is None else model.mimic[j]
                jj = j if mim is None else mim[0]
                out.add(model.joints[jj].name)
                j = model.body_parents[j]
    return sorted(out, key=lambda nm: model.joint_names.index(nm) if nm in model.joint_names else 99)


def refuse_unexcited(bad, bp, reg, sums=None):
    lines = []
    for combo in bad[:6]:
        names = [f"β{k + 1} ({' + '.join(nm for _, nm in bp.combination(k)[:3])}"
                 f"{' + …' if len(bp.combination(k)) > 3 else ''})" for k in combo[:4]]
        joints = sorted({j for k in combo for j in joints_of(bp, reg, k)})
        lines.append(f"{', '.join(names)} — acting through joints {', '.join(joints)}")
    still = ""
    if sums is not None:
        G, _, _, rows = sums
        rng = [(nm, r) for nm, r in zip(reg.model.joint_names, rows) if r == 0]
        if rng:
            still = f"; joints with no usable rows (not moving, or always near zero velocity): {[n for n, _ in rng]}"
    raise IdentifyError(f"the motion leaves {len(bad)} combination(s) of base parameters unidentifiable: "
                        + "; ".join(lines) + still
                        + ". Record motion that moves those joints over more of their range, faster and "
                          "with reversals (an excitation trajectory: doc/identify.md)")


def estimate(arrays, reg, bp, nominal=None, has_nominal=None, consistent: bool = True,
             regularisation: float = REGULARISATION, solver: str = "CLARABEL") -> Fit:
    """WLS then the SDP (see the module docstring). ``arrays``: ``Sums.arrays()``; ``nominal``:
    π of the description (None: no nominal values); ``has_nominal``: per body."""
    import time
    G, b, c, rows = arrays
    Gb, bb = base_normal(G, b, bp)
    A = Gb.sum(axis=0)
    cond, cond_s, bad = excitation(A, bp, reg)
    if bad:
        refuse_unexcited(bad, bp, reg, arrays)
    warns = []
    if cond_s > POOR:
        warns.append(f"poor excitation: the scaled condition number of the base regressor is {cond_s:.3g} "
                     f"(> {POOR:g}); the estimate of some base parameters is uncertain (see their std)")
    r = bb.sum(axis=0)
    beta_ols = np.linalg.solve(A, r)
    total_rows = max(int(np.sum(rows)), 1)
    dof = np.maximum(rows - bp.rank * rows / total_rows, 1.0)
    res = sse(beta_ols, Gb, bb, c)
    sigma = np.sqrt(np.maximum(res / dof, 1e-300))
    floor = 1e-9 * max(float(np.sqrt(np.max(c / np.maximum(rows, 1)))), 1e-12)
    sigma = np.maximum(sigma, floor)
    w = 1.0 / sigma ** 2
    Aw = np.einsum("j,jpq->pq", w, Gb)
    rw = np.einsum("j,jp->p", w, bb)
    beta = np.linalg.solve(Aw, rw)
    cov = np.linalg.inv(Aw)
    beta_std = np.sqrt(np.maximum(np.diag(cov), 0.0))
    loss_u = float(np.sum(w * sse(beta, Gb, bb, c)))
    pi_ls = np.linalg.lstsq(bp.K, beta, rcond=None)[0]
    fit = Fit(beta, beta_std, beta_ols, sigma, pi_ls, pi_ls, cond, cond_s, loss_u, loss_u, warnings=warns)
    if not consistent:
        return fit
    t0 = time.perf_counter()
    pi, status = _sdp(reg, bp, Aw, beta, nominal, has_nominal, regularisation, total_rows, solver)
    fit.sdp_seconds = time.perf_counter() - t0
    fit.sdp_status = status
    fit.pi = pi
    fit.loss_constrained = float(np.sum(w * sse(bp.K @ pi, Gb, bb, c)))
    fit.min_eig_J = [float(np.linalg.eigvalsh(pseudo_inertia_of(pi[10 * k:10 * k + 10]))[0])
                     for k in range(reg.bodies)]
    return fit


def _metric() -> np.ndarray:
    """D: the regulariser's per-parameter scale (m: 1, m·c: 1/ℓ, inertia: 1/ℓ²)."""
    return np.array([1.0] + [1.0 / LENGTH] * 3 + [1.0 / LENGTH ** 2] * 6)


def _sdp(reg, bp, Aw, beta, nominal, has_nominal, lam, rows, solver):
    import clarabel  # noqa: F401 - the solver cvxpy hands the SDP to by name: fail here if it is missing
    import cvxpy as cp
    p = reg.p
    nb = reg.bodies
    x = cp.Variable(p)
    # the data term: (Kπ − β)ᵀ A_w (Kπ − β) = ‖Lᵀ(Kπ − β)‖², A_w = L Lᵀ; normalised by the rows
    L = np.linalg.cholesky(0.5 * (Aw + Aw.T))
    M = L.T @ bp.K / np.sqrt(rows)
    target = L.T @ beta / np.sqrt(rows)
    terms = [cp.sum_squares(M @ x - target)]
    cons = []
    D = _metric()
    reg_w = []
    centre = np.zeros(p)
    for k in range(nb):
        sl = slice(10 * k, 10 * k + 10)
        if nominal is not None and (has_nominal is None or has_nominal[k]):
            centre[sl] = nominal[sl]
        reg_w.append(D)
        X = cp.Variable((4, 4), PSD=True)
        cons.append(cp.vec(X, order="F") == _JMAP @ x[sl] - EPS_J * np.eye(4).ravel())
    W = np.concatenate(reg_w)
    terms.append(lam * cp.sum_squares(cp.multiply(W, x[:10 * nb] - centre[:10 * nb])))
    for kind in ("viscous", "coulomb"):
        if kind in reg.friction:
            cols = [reg.friction_column(j, kind) for j in range(reg.model.n)]
            cons.append(x[cols] >= 0)
    prob = cp.Problem(cp.Minimize(sum(terms)), cons)
    try:
        prob.solve(solver=solver)
    except cp.error.SolverError:
        prob.solve(solver="SCS", eps=1e-9, max_iters=200000)
    if x.value is None:
        raise IdentifyError(f"the physical-consistency SDP failed: {prob.status}")
    return np.asarray(x.value, dtype=float), str(prob.status)


def describe_body(pi_b) -> str:
    return ", ".join(f"{nm}={v:.6g}" for nm, v in zip(PARAMS, pi_b))
