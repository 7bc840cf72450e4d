"""Base parameters (ledyn_ros/identify/base.py): the rank of the regressor by pivoted QR, and the
combinations of standard parameters that make each base parameter."""
from __future__ import annotations

import warnings

import numpy as np
import pytest

from urdf_reference import description, states
from ledyn_ros.dynamics import load_model
from ledyn_ros.identify.base import base_of_matrix, base_parameters
from ledyn_ros.identify.regressor import Regressor


def load(text, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_model(text, **kw)


@pytest.mark.parametrize("robot, root, tip, expected", [
    ("ur_description/urdf/ur5_robot.urdf", None, "tool0", 36),
    ("ur_description/urdf/ur10_robot.urdf", None, "tool0", 36),
    # Gaz et al. 2019: 43 for the Panda's 7 joints; the hand and fingers (held) are part of link 8's
    # body, which is rigid on link 7, so the chain to the hand has the same 43
    ("panda_description/urdf/panda.urdf", "panda_link0", "panda_link8", 43),
    ("panda_description/urdf/panda.urdf", "panda_link0", "panda_hand", 43),
])
def test_inertial_base_parameter_counts(robot, root, tip, expected):
    m = load(description(robot), root=root, tip=tip)
    reg = Regressor(m)                       # viscous and Coulomb columns too: independent of the rest
    bp = base_parameters(reg)
    assert bp.rank_inertial == expected
    assert bp.rank == expected + 2 * m.n
    # the combination is exact: Y π = Y_b K π for any π, at states the base was not computed from
    q, qd, qdd = states(m.n, 30, seed=99)
    Y = reg.matrix(q, qd, qdd)
    pi = np.random.default_rng(0).normal(size=reg.p)
    lhs, rhs = Y @ pi, bp.reduce(Y) @ bp.of(pi)
    assert np.abs(lhs - rhs).max() < 1e-10 * np.abs(lhs).max()
    # the base regressor has full column rank at these states
    assert np.linalg.matrix_rank(bp.reduce(Y).reshape(-1, bp.rank)) == bp.rank


def test_puma_and_planar_counts_and_a_readable_combination():
    bp = base_parameters(Regressor(load_model("puma560"), friction=()))
    assert bp.rank_inertial == bp.rank == 36
    text = base_parameters(Regressor(load_model("planar2"), friction=())).describe()
    # a planar arm in a vertical plane: 3 parameters per link (m·c_x, m·c_y, I_zz), the second
    # link's mass lumped into the first link's
    assert text.count("\n") >= 5 and "never act on any joint force" in text
    assert text.startswith("β1 ")


def test_deterministic_and_seed_independent():
    m = load(description("ur_description/urdf/ur5_robot.urdf"), tip="tool0")
    reg = Regressor(m)
    a, b = base_parameters(reg), base_parameters(reg)
    assert np.array_equal(a.base, b.base) and np.array_equal(a.K, b.K)
    c = base_parameters(reg, seed=7)
    assert c.rank == a.rank


def test_rank_of_poor_motion_is_lower():
    """Motion of one joint only identifies few combinations: the rank says so."""
    m = load_model("puma560")
    reg = Regressor(m, friction=())
    q, qd, qdd = states(m.n, 100, seed=1)
    for x in (q, qd, qdd):
        x[:, 1:] = 0.0
    bp = base_of_matrix(reg.matrix(q, qd, qdd).reshape(-1, reg.p), reg.names, reg.n_inertial)
    assert 0 < bp.rank < 36
