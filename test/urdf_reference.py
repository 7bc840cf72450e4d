"""Pinocchio as the independent reference for URDF models: the full model of a description
(``buildModelFromXML``, urdfdom's parser) or, with joints held, ``buildReducedModel``.

Used by the URDF tests; no ledyn_ros kinematics or dynamics in here.
"""
from __future__ import annotations

import importlib.metadata
from pathlib import Path

import numpy as np
import pinocchio as pin

PARTS = ("inertial", "coriolis", "gravity", "total")


def robots_dir() -> Path:
    """The robot descriptions the pinned ``example-robot-data`` wheel ships."""
    dist = importlib.metadata.distribution("example-robot-data")
    return Path(dist.locate_file("cmeel.prefix/share/example-robot-data/robots"))


def description(rel: str) -> str:
    """One description's text, as a user has it (``rel``: below ``robots_dir()``)."""
    return (robots_dir() / rel).read_text()


def rel_err(a, b) -> float:
    """max over states of ‖a − b‖∞ / ‖b‖∞."""
    a, b = np.atleast_2d(a), np.atleast_2d(b)
    scale = np.maximum(np.abs(b).max(axis=1), 1e-300)
    return float((np.abs(a - b).max(axis=1) / scale).max())


def _config(pm, values: dict) -> np.ndarray:
    """Pinocchio's q for joint positions by name (continuous joints as cos, sin; others 0)."""
    q = pin.neutral(pm)
    for jid in range(1, pm.njoints):
        jm = pm.joints[jid]
        x = values.get(pm.names[jid], 0.0)
        if jm.nq == 2:
            q[jm.idx_q:jm.idx_q + 2] = np.cos(x), np.sin(x)
        elif jm.nq == 1:
            q[jm.idx_q] = x
    return q


def pin_parts(urdf: str, names, q, qd, qdd, gravity=(0.0, 0.0, -9.81), held=None, mimic=None):
    """Pinocchio's (inertial, coriolis, gravity, total) in the order of ``names`` for states (N, n).

    ``held``: joint name -> position for every moving joint of the URDF not in ``names`` (default 0;
    all such joints are locked with buildReducedModel). ``mimic``: joint name -> (master,
    multiplier, offset): such joints are not in ``names``; they follow their master in q, q̇, q̈
    and their torque is added to the master's times the multiplier (the projection of the full
    model's torques onto the independent joints).
    """
    full = pin.buildModelFromXML(urdf)
    mimic = dict(mimic or {})
    held = dict(held or {})
    keep = set(names) | set(mimic)
    lock = [jid for jid in range(1, full.njoints) if full.names[jid] not in keep]
    pm = pin.buildReducedModel(full, lock, _config(full, held)) if lock else full
    pm.gravity.linear = np.array(gravity, dtype=float)
    data = pm.createData()
    index = {pm.names[jid]: pm.joints[jid].idx_v for jid in range(1, pm.njoints)}
    assert set(index) == keep, (sorted(index), sorted(keep))
    q, qd, qdd = (np.atleast_2d(x) for x in (q, qd, qdd))
    out = {p: np.empty_like(q) for p in PARTS}
    for k in range(q.shape[0]):
        val = {nm: [q[k, i], qd[k, i], qdd[k, i]] for i, nm in enumerate(names)}
        for nm, (master, mult, off) in mimic.items():
            mq, mqd, mqdd = val[master]
            val[nm] = [mult * mq + off, mult * mqd, mult * mqdd]
        qp = _config(pm, {nm: v[0] for nm, v in val.items()})
        v, a = np.zeros(pm.nv), np.zeros(pm.nv)
        for nm, (_, vd, vdd) in val.items():
            v[index[nm]], a[index[nm]] = vd, vdd
        g = pin.computeGeneralizedGravity(pm, data, qp).copy()
        taus = {"gravity": g, "inertial": pin.rnea(pm, data, qp, np.zeros(pm.nv), a) - g,
                "coriolis": pin.nonLinearEffects(pm, data, qp, v) - g, "total": pin.rnea(pm, data, qp, v, a).copy()}
        for p, tau in taus.items():
            row = np.array([tau[index[nm]] for nm in names])
            for nm, (master, mult, _) in mimic.items():
                row[list(names).index(master)] += mult * tau[index[nm]]
            out[p][k] = row
    return out


def states(n, N, seed):
    rng = np.random.default_rng(seed)
    return rng.uniform(-1.5, 1.5, (N, n)), rng.uniform(-2.0, 2.0, (N, n)), rng.uniform(-3.0, 3.0, (N, n))


def payload_on(text, frame, mass, com, I):
    """The description with the payload as a fixed link on ``frame`` (for Pinocchio)."""
    c = " ".join(repr(float(v)) for v in com)
    I = [[float(x) for x in row] for row in I]
    extra = (f'<joint name="payload_joint" type="fixed"><parent link="{frame}"/><child link="payload"/></joint>'
             f'<link name="payload"><inertial><origin xyz="{c}"/><mass value="{mass}"/>'
             f'<inertia ixx="{I[0][0]!r}" ixy="{I[0][1]!r}" ixz="{I[0][2]!r}" iyy="{I[1][1]!r}" '
             f'iyz="{I[1][2]!r}" izz="{I[2][2]!r}"/></inertial></link>')
    return text.replace("</robot>", extra + "</robot>")
