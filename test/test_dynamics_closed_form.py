"""Closed-form cases first: a planar 2-link arm (textbook D, C, G) and a single prismatic joint."""
import numpy as np
import pytest

from ledyn_ros.dynamics import (coriolis_tensor, gravity_vector, inertia_matrix, load_model, model_from_dict,
                                split_torques)

L1, L2, M1, M2, G0 = 1.0, 0.8, 2.0, 1.5, 9.81
LC1, LC2 = L1 / 2, L2 / 2
I1, I2 = M1 * L1 ** 2 / 12, M2 * L2 ** 2 / 12


def textbook(q, qd, qdd):
    """Spong, Hutchinson & Vidyasagar §7.4: planar elbow arm with uniform rods, gravity along −y."""
    c2, s2 = np.cos(q[1]), np.sin(q[1])
    d11 = M1 * LC1 ** 2 + M2 * (L1 ** 2 + LC2 ** 2 + 2 * L1 * LC2 * c2) + I1 + I2
    d12 = M2 * (LC2 ** 2 + L1 * LC2 * c2) + I2
    d22 = M2 * LC2 ** 2 + I2
    D = np.array([[d11, d12], [d12, d22]])
    h = -M2 * L1 * LC2 * s2
    c = np.array([h * (2 * qd[0] * qd[1] + qd[1] ** 2), -h * qd[0] ** 2])
    g = np.array([(M1 * LC1 + M2 * L1) * G0 * np.cos(q[0]) + M2 * LC2 * G0 * np.cos(q[0] + q[1]),
                  M2 * LC2 * G0 * np.cos(q[0] + q[1])])
    return D, c, g


@pytest.mark.parametrize("method", ["ne", "le"])
def test_planar_two_link_matches_textbook(method, rng):
    model = load_model("planar2")
    for _ in range(20):
        q, qd, qdd = rng.uniform(-3, 3, size=(3, 2))
        D, c, g = textbook(q, qd, qdd)
        s = split_torques(model, q, qd, qdd, method=method)
        np.testing.assert_allclose(s.inertial, D @ qdd, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s.coriolis, c, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s.gravity, g, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(inertia_matrix(model, q), D, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(gravity_vector(model, q), g, rtol=1e-12, atol=1e-12)


def test_planar_two_link_coriolis_tensor(rng):
    """P_ijk of eq. (16) against the textbook Christoffel form: only P_112, P_121, P_122, P_211."""
    model = load_model("planar2")
    q = rng.uniform(-3, 3, size=2)
    h = -M2 * L1 * LC2 * np.sin(q[1])
    C = coriolis_tensor(model, q)
    expect = np.zeros((2, 2, 2))
    expect[0, 0, 1] = expect[0, 1, 0] = h          # 2 h q̇1 q̇2 split over (1,2) and (2,1)
    expect[0, 1, 1] = h
    expect[1, 0, 0] = -h
    np.testing.assert_allclose(C, expect, atol=1e-12)


PRISMATIC = {
    "name": "slider", "dh_convention": "standard", "gravity": [0.0, 0.0, -9.81],
    "joints": [{"name": "lift", "type": "prismatic", "a": 0.0, "alpha": 0.0, "d": 0.0, "theta": 0.0,
                "link": {"name": "carriage", "mass": 3.0, "com": [0.1, 0.0, 0.2],
                         "inertia": [0.01, 0.02, 0.02]}}],
}


@pytest.mark.parametrize("method", ["ne", "le"])
def test_single_vertical_prismatic_joint(method):
    """F = m q̈ + m g, no velocity term, whatever the COM and inertia."""
    model = model_from_dict(PRISMATIC)
    for q, qd, qdd in [(0.3, 2.0, -1.5), (-1.0, -4.0, 7.0)]:
        s = split_torques(model, [q], [qd], [qdd], method=method)
        assert s.inertial[0] == pytest.approx(3.0 * qdd, abs=1e-12)
        assert s.coriolis[0] == pytest.approx(0.0, abs=1e-12)
        assert s.gravity[0] == pytest.approx(3.0 * 9.81, abs=1e-12)
        assert s.total[0] == pytest.approx(3.0 * (qdd + 9.81), abs=1e-12)


def test_single_prismatic_joint_with_payload():
    model = model_from_dict(PRISMATIC).with_payload(2.0, com=(0.5, -0.2, 0.1))
    s = split_torques(model, [0.0], [1.0], [2.0])
    assert s.total[0] == pytest.approx(5.0 * (2.0 + 9.81), abs=1e-12)
