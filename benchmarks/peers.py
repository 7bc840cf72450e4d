"""What the core benchmarks share (bench_core.py, bench_trees.py): Pinocchio as the peer -- its
model of one of ours, its three calls for the split, its state for a tree with continuous joints --
the pinned example-robot-data URDFs, and the timer of a block of calls."""
from __future__ import annotations

import importlib.metadata
import time
from pathlib import Path

import numpy as np
import pinocchio as pin

from ledyn_ros.dynamics.urdf_export import to_urdf

ROBOTS = Path(importlib.metadata.distribution("example-robot-data").locate_file(
    "cmeel.prefix/share/example-robot-data/robots"))


def robot_text(rel: str) -> str:
    """A URDF of the pinned example-robot-data wheel, by its path under ``robots/``."""
    return (ROBOTS / rel).read_text()


def pin_setup(model):
    """Pinocchio's model and data of one of ours (its URDF export, the same gravity)."""
    pm = pin.buildModelFromXML(to_urdf(model))
    pm.gravity.linear[:] = model.gravity
    return pm, pm.createData()


def pin_split(pm, pd, q, qd, qdd):
    """The three parts and the total from Pinocchio's three calls."""
    G = pin.computeGeneralizedGravity(pm, pd, q)
    nle = pin.nonLinearEffects(pm, pd, q, qd)
    tau = pin.rnea(pm, pd, q, qd, qdd)
    return tau - nle, nle - G, G, tau


def pin_state(model, pm, q, qd, qdd):
    """Pinocchio's (q, v, a) for one state of ``model`` (by name; continuous joints as cos, sin),
    and where our joints are in its vectors."""
    qp, v, a = pin.neutral(pm), np.zeros(pm.nv), np.zeros(pm.nv)
    for i, nm in enumerate(model.joint_names):
        jm = pm.joints[pm.getJointId(nm)]
        if jm.nq == 2:
            qp[jm.idx_q:jm.idx_q + 2] = np.cos(q[i]), np.sin(q[i])
        else:
            qp[jm.idx_q] = q[i]
        v[jm.idx_v], a[jm.idx_v] = qd[i], qdd[i]
    order = [pm.joints[pm.getJointId(nm)].idx_v for nm in model.joint_names]
    return qp, v, a, order


def per_call(fn, n):
    """Seconds per call of ``fn()``, over a block of ``n`` calls."""
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n
