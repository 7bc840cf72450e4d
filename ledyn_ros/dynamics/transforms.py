"""Homogeneous transforms (4x4) and the Denavit-Hartenberg link matrices H_l of the report (§2).

Everything here is plain numpy and works on one transform or on a batch with leading axes.
"""
from __future__ import annotations

import numpy as np


def homogeneous(R, p) -> np.ndarray:
    """4x4 transform from a rotation ``R`` (3x3) and a translation ``p`` (3,)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def _cos_sin(a: float) -> tuple[float, float]:
    """cos and sin, exact at multiples of π/2 (so that DH's α = ±π/2 gives true zeros, which the
    symbolic Newton-Euler kernel folds away)."""
    k = a / (0.5 * np.pi)
    if abs(k - round(k)) < 1e-12:
        return ((1.0, 0.0), (0.0, 1.0), (-1.0, 0.0), (0.0, -1.0))[int(round(k)) % 4]
    return float(np.cos(a)), float(np.sin(a))


def rot_x(a: float) -> np.ndarray:
    c, s = _cos_sin(a)
    return homogeneous([[1, 0, 0], [0, c, -s], [0, s, c]], [0, 0, 0])


def rot_z(a: float) -> np.ndarray:
    c, s = _cos_sin(a)
    return homogeneous([[c, -s, 0], [s, c, 0], [0, 0, 1]], [0, 0, 0])


def trans(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    return homogeneous(np.eye(3), [x, y, z])


def rpy_matrix(rpy) -> np.ndarray:
    """Rotation of URDF roll-pitch-yaw (fixed axes x, y, z): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def matrix_rpy(R) -> tuple[float, float, float]:
    """Inverse of :func:`rpy_matrix` (roll, pitch, yaw), valid away from pitch = ±π/2 and at it."""
    R = np.asarray(R, dtype=float)
    pitch = float(np.arctan2(-R[2, 0], np.hypot(R[0, 0], R[1, 0])))
    if abs(np.cos(pitch)) > 1e-12:
        roll = float(np.arctan2(R[2, 1], R[2, 2]))
        yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    else:  # gimbal lock: put everything in yaw
        roll = 0.0
        yaw = float(np.arctan2(-R[0, 1], R[1, 1]))
    return roll, pitch, yaw


def inverse(T: np.ndarray) -> np.ndarray:
    """Inverse of homogeneous transforms (..., 4, 4) without a general matrix inverse."""
    T = np.asarray(T, dtype=float)
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def axis_motion(axis, prismatic: bool, q) -> np.ndarray:
    """The joint's own motion: rotation by ``q`` about ``axis`` (Rodrigues) or translation ``q·axis``.

    ``q`` may be a scalar or an array; the result has shape ``q.shape + (4, 4)``.
    """
    q = np.asarray(q, dtype=float)
    u = np.asarray(axis, dtype=float)
    out = np.zeros(q.shape + (4, 4))
    out[..., 3, 3] = 1.0
    if prismatic:
        out[..., 0, 0] = out[..., 1, 1] = out[..., 2, 2] = 1.0
        out[..., :3, 3] = q[..., None] * u
        return out
    K = np.array([[0, -u[2], u[1]], [u[2], 0, -u[0]], [-u[1], u[0], 0]])
    s, c = np.sin(q)[..., None, None], np.cos(q)[..., None, None]
    out[..., :3, :3] = np.eye(3) + s * K + (1.0 - c) * (K @ K)
    return out


def dh_split(convention: str, prismatic: bool, a: float, alpha: float, d: float, theta: float):
    """Write a DH link matrix as ``pre · motion(q + offset) · post`` with the motion about/along z.

    standard DH (Paul 1981):  H = Rz(θ) Tz(d) Tx(a) Rx(α)
    modified DH (Craig 1986): H = Rx(α_{i-1}) Tx(a_{i-1}) Rz(θ_i) Tz(d_i)
    For a revolute joint θ is the variable (``theta`` is its offset), for a prismatic one d is.
    Returns ``(pre, post, offset)``.
    """
    if convention == "standard":
        if prismatic:   # Rz(θ) and Tz(d) commute: put the variable Tz(d) first
            return np.eye(4), rot_z(theta) @ trans(x=a) @ rot_x(alpha), d
        return np.eye(4), trans(z=d) @ trans(x=a) @ rot_x(alpha), theta
    if convention == "modified":
        pre = rot_x(alpha) @ trans(x=a)
        if prismatic:
            return pre @ rot_z(theta), np.eye(4), d
        return pre, trans(z=d), theta
    raise ValueError(f"unknown DH convention '{convention}' (expected 'standard' or 'modified')")
