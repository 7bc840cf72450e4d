"""The report's Lagrange-Euler formulation (Zomaya & Morris 1988, §2-3), term by term, in numpy.

    F_i = Σ_j P_ij q̈_j + Σ_j Σ_k P_ijk q̇_j q̇_k + P_i                                    (2)

Every function takes one configuration ``q`` of shape (n,) or a batch (N, n); batch axes lead.
Indices in code are 0-based (joint 0 is the report's joint 1). The report's terms are those of a
serial arm: a kinematic tree or a model with mimic joints is refused (Newton-Euler takes those).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ModelError
from .transforms import axis_motion, inverse


def _serial_only(model) -> None:
    """The terms of eqs. (7)-(16) index joints along one chain, each joint its own coordinate."""
    if not model.serial:
        what = "a kinematic tree" if model.parents is not None else "a chain with mimic joints"
        raise ModelError(f"'{model.name}' is {what}: the Lagrange-Euler terms are for a serial arm; use "
                         "method='ne' (Newton-Euler takes trees and mimic joints), or load one chain with "
                         "tip=", source=model.source, field="method")


@dataclass(frozen=True)
class LETerms:
    """The configuration-dependent "pre-required terms" of Table 1, case I: H_l and ^lΔ_i.

    H:      (..., n, 4, 4)   H_l = ^0T_l, base to link l (the report's H_l, §2)
    delta:  (..., n, n, 3)   ^lδ_i, rotational part of ^lΔ_i, indexed [l, i]   (eq. 8)
    d:      (..., n, n, 3)   ^ld_i, translational part of ^lΔ_i, indexed [l, i] (eq. 8)
    Delta:  (..., n, n, 3, 4) the top three rows of ^lΔ_i (the last row is zero), [l, i]
    """
    H: np.ndarray
    delta: np.ndarray
    d: np.ndarray
    Delta: np.ndarray


def link_transforms(model, q) -> np.ndarray:
    """H_l = A_1 A_2 … A_l for every link l, shape (..., n, 4, 4)."""
    _serial_only(model)
    q = np.asarray(q, dtype=float)
    H = np.empty(q.shape + (4, 4))
    prev = None
    for i, jt in enumerate(model.joints):
        A = jt.pre @ axis_motion(jt.axis, jt.prismatic, q[..., i] + jt.offset) @ jt.post
        prev = A if prev is None else prev @ A
        H[..., i, :, :] = prev
    return H


def _skew(v):
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def delta_matrices(model, q, H=None) -> LETerms:
    """The differential transforms ^lΔ_i of eq. (8), with ∂H_l/∂q_i = H_l ^lΔ_i (eq. 11.1).

    With X = [n o a p] the pose of link l in joint i's own frame (Paul's ^{i-1}T_l when the joint
    turns about z), eq. (8) reads, for a revolute joint turning about z,
        ^lδ_i = (n_z, o_z, a_z),   ^ld_i = (−n_x p_y + n_y p_x, −o_x p_y + o_y p_x, −a_x p_y + a_y p_x),
    and for a prismatic joint ^lδ_i = 0, ^ld_i = (n_z, o_z, a_z). For a joint axis u in any
    direction this is ^lδ_i = Rᵀu, ^ld_i = Rᵀ(u × p) (revolute) and ^ld_i = Rᵀu (prismatic), which
    is what is computed. ^lΔ_i = 0 when i > l.
    """
    _serial_only(model)
    H = link_transforms(model, q) if H is None else H
    n = model.n
    batch = H.shape[:-3]
    eye = np.broadcast_to(np.eye(4), batch + (1, 4, 4))
    H_parent = np.concatenate((eye, H[..., :-1, :, :]), axis=-3)           # H_{i-1}, H_0 = 1
    pre = np.stack([j.pre for j in model.joints])
    F = H_parent @ pre                                                     # joint i's frame in the base
    X = inverse(F)[..., None, :, :, :] @ H[..., :, None, :, :]             # [l, i]: link l in frame i
    R, p = X[..., :3, :3], X[..., :3, 3]
    u = np.stack([j.axis for j in model.joints])                          # (n, 3), indexed by i
    RT = np.swapaxes(R, -1, -2)
    Rtu = np.einsum("...lirc,ic->...lir", RT, u)
    Rt_uxp = np.einsum("...lirc,...lic->...lir", RT, np.cross(u[None, :, :], p))
    prism = model.prismatic[None, :, None]
    delta = np.where(prism, 0.0, Rtu)
    d = np.where(prism, Rtu, Rt_uxp)
    mask = (np.arange(n)[:, None] >= np.arange(n)[None, :])[..., None]   # l >= i
    delta = delta * mask
    d = d * mask
    Delta = np.concatenate((_skew(delta), d[..., None]), axis=-1)
    return LETerms(H, delta, d, Delta)


def P_ij(model, terms: LETerms) -> np.ndarray:
    """Effective and coupling inertias, eq. (7) (= eq. 3 and the expanded trace of eq. 9):

        P_ij = Σ_{l ≥ max(i,j)} tr( ^lΔ_j ^lJ ^lΔ_iᵀ )

    i.e. the inertia matrix D(q), shape (..., n, n). Symmetric by construction of the trace.
    """
    return np.einsum("...ljab,lbc,...liac->...ij", terms.Delta, model.J, terms.Delta, optimize=True)


def P_ijk(model, terms: LETerms) -> np.ndarray:
    """Coriolis and centripetal coefficients, eqs. (11)-(17):

        P_ijk = Σ_{l ≥ max(i,j,k)} tr( ^lΔ_j ^lΔ_k ^lJ ^lΔ_iᵀ )                        (16)

    Eq. (14), ∂²H_l/∂q_j∂q_k = H_l ^lΔ_j ^lΔ_k, drops the second term of eq. (12), H_l ∂^lΔ_k/∂q_j.
    That term is zero exactly when j ≤ k (^lΔ_k depends on q_k … q_l only, and not on q_k either),
    so eq. (14) is exact with the factors ordered j ≤ k; for j > k the mixed partial is symmetric
    and the product is taken as ^lΔ_k ^lΔ_j. Hence P_ijk = P_ikj (the report's symmetry 2).
    Returns shape (..., n, n, n), indexed [i, j, k].
    """
    Dl = terms.Delta
    # W[l, j, k] = ^lΔ_j ^lΔ_k, top three rows: [δ̂_j δ̂_k | δ̂_j d_k] (the last row of Δ is zero)
    W = np.einsum("...ljab,...lkbc->...ljkac", Dl[..., :3], Dl)
    n = model.n
    lower = np.arange(n)[:, None] > np.arange(n)[None, :]               # j > k: use Δ_k Δ_j
    W = np.where(lower[:, :, None, None], np.swapaxes(W, -3 - 1, -3), W)
    return np.einsum("...ljkab,lbc,...liac->...ijk", W, model.J, Dl, optimize=True)


def P_i(model, terms: LETerms) -> np.ndarray:
    """Gravity loading, eq. (5) with eq. (11.1) (the form of eq. 10):

        P_i = −Σ_{l ≥ i} m_l gᵀ (∂H_l/∂q_i) ^lr̄_l = −Σ_{l ≥ i} (R_lᵀ g) · (^lΔ_i ^lJ e_4)

    since m_l ^lr̄_l = ^lJ e_4 (the last column of the pseudo-inertia). Shape (..., n).
    """
    g_link = np.einsum("...lrc,r->...lc", terms.H[..., :3, :3], np.asarray(model.gravity, dtype=float))
    moment = model.J[:, :, 3]                                            # (n, 4): m_l r̄_l
    Dr = np.einsum("...liab,lb->...lia", terms.Delta, moment)          # ^lΔ_i m_l r̄_l
    return -np.einsum("...lc,...lic->...i", g_link, Dr)


def inertia_matrix(model, q) -> np.ndarray:
    """D(q) = [P_ij], eq. (7)."""
    return P_ij(model, delta_matrices(model, q))


def coriolis_tensor(model, q) -> np.ndarray:
    """[P_ijk], eq. (16)."""
    return P_ijk(model, delta_matrices(model, q))


def gravity_vector(model, q) -> np.ndarray:
    """G(q) = [P_i], eq. (10)."""
    return P_i(model, delta_matrices(model, q))


def le_split(model, q, qd, qdd):
    """(inertial, coriolis, gravity) of eq. (2) from the report's terms; shapes follow ``q``."""
    terms = delta_matrices(model, q)
    D = P_ij(model, terms)
    C = P_ijk(model, terms)
    G = P_i(model, terms)
    inertial = np.einsum("...ij,...j->...i", D, qdd)
    coriolis = np.einsum("...ijk,...j,...k->...i", C, qd, qd)
    return inertial, coriolis, G
