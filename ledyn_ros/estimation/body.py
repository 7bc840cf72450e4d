"""The payload as a body: its ten inertial parameters π = (m, m·c, Ī about the frame origin), the
4×4 pseudo-inertia (the report's ^lJ after eq. 5), a change of frame, the projection to a physically
consistent body (Wensing, Kim & Slotine 2017, IEEE RA-L 3(1)), and :class:`Estimate`, what the
estimator publishes. Plain numpy, ROS-free."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PARAMETERS = ("m", "hx", "hy", "hz", "ixx", "iyy", "izz", "ixy", "ixz", "iyz")   # π, as payload_vector


# ---- π <-> pseudo-inertia, and a change of frame -------------------------------------------------
def pseudo_of(pi) -> np.ndarray:
    """The pseudo-inertia J = ∫ [r; 1][r; 1]ᵀ dm (4×4) of π (inertia about the frame origin):
    top-left ½ tr(Ī)·1 − Ī, last column (h, m) (the report's ^lJ, after eq. 5)."""
    m, hx, hy, hz, ixx, iyy, izz, ixy, ixz, iyz = (float(x) for x in pi)
    I = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    J = np.empty((4, 4))
    J[:3, :3] = 0.5 * np.trace(I) * np.eye(3) - I
    J[:3, 3] = J[3, :3] = (hx, hy, hz)
    J[3, 3] = m
    return J


def pi_of(J) -> np.ndarray:
    """π back from a pseudo-inertia: Ī = tr(Σ)·1 − Σ for Σ its top-left block."""
    J = 0.5 * (np.asarray(J, dtype=float) + np.asarray(J, dtype=float).T)
    S = J[:3, :3]
    I = np.trace(S) * np.eye(3) - S
    return np.array([J[3, 3], J[0, 3], J[1, 3], J[2, 3], I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])


def frame_change(T) -> np.ndarray:
    """M (10×10) with π_B = M π_P, for T (4×4) the pose of frame P in frame B: J_B = T J_P Tᵀ."""
    T = np.asarray(T, dtype=float)
    return np.column_stack([pi_of(T @ pseudo_of(e) @ T.T) for e in np.eye(10)])


def pi_from_body(mass: float, com, inertia_com) -> np.ndarray:
    """π of a body (mass, COM, inertia about the COM), all in the same frame (parallel axis)."""
    c = np.asarray(com, dtype=float)
    I = np.asarray(inertia_com, dtype=float) + mass * (np.dot(c, c) * np.eye(3) - np.outer(c, c))
    return np.array([mass, *(mass * c), I[0, 0], I[1, 1], I[2, 2], I[0, 1], I[0, 2], I[1, 2]])


def body_from_pi(pi) -> tuple[float, np.ndarray, np.ndarray]:
    """(mass, COM, inertia about the COM) of π; a massless π gives COM 0 and Ī as the inertia."""
    pi = np.asarray(pi, dtype=float)
    m = float(pi[0])
    ixx, iyy, izz, ixy, ixz, iyz = pi[4:]
    I = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    if m <= 0.0:
        return max(m, 0.0), np.zeros(3), I
    c = pi[1:4] / m
    return m, c, I - m * (np.dot(c, c) * np.eye(3) - np.outer(c, c))


def consistent(pi, floor: float = 1e-9) -> np.ndarray:
    """π projected to a physically consistent body (Wensing, Kim & Slotine 2017): its pseudo-inertia's
    eigenvalues clipped at ``floor``·(its largest, at least 1), which makes m ≥ 0, the inertia about the
    COM positive semi-definite and its principal moments satisfy the triangle inequality. The
    nearest consistent π in the Frobenius norm of J; a consistent π comes back unchanged."""
    J = pseudo_of(pi)
    lam, U = np.linalg.eigh(J)
    lo = floor * max(float(lam[-1]), 0.0)
    if lam[0] >= lo:
        return np.asarray(pi, dtype=float).copy()
    return pi_of((U * np.maximum(lam, lo)) @ U.T)


@dataclass(frozen=True)
class Estimate:
    """A payload: mass (kg), COM (m) and inertia about the COM (kg·m²) in ``frame``, with the σ of
    mass and COM (the largest σ of its three coordinates; inf without mass), at ``stamp_ns`` (of the
    state it is fitted up to: the window's and the block's delay behind the newest)."""
    mass: float
    com: np.ndarray
    inertia: np.ndarray
    frame: str
    sigma_mass: float
    sigma_com: float
    stamp_ns: int

    @property
    def empty(self) -> bool:
        return self.mass == 0.0
