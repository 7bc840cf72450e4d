"""The core's one-state call (ledyn_ros/dynamics/one_state.py): from floats, the same numbers as the
array calls bit for bit, the parts by name, the Lagrange-Euler terms to rounding, and whether its
kernels are machine code."""
import dataclasses

import numba  # noqa: F401 - the jit extra, pinned in requirements/test.lock: the compiled path is tested, never skipped
import numpy as np
import pytest

from ledyn_ros.dynamics import OneState, Parts, inverse_dynamics, load_model, split_torques
from test_urdf_model import ARM

MODELS = {
    "puma560": load_model("puma560"),
    "stanford+body": load_model("stanford").with_payload(1.5, com=(0.01, -0.02, 0.05),
                                                         inertia=np.diag([2e-3, 3e-3, 4e-3])),
    "planar2+paper": load_model("planar2").with_payload(0.5, payload_model="paper"),
    "urdf arm": load_model(ARM, tip="tool0"),
}


def states(model, rng, k):
    q = rng.uniform(-np.pi, np.pi, size=(k, model.n))
    q[:, model.prismatic] = rng.uniform(0.3, 1.2, size=(k, int(model.prismatic.sum())))
    return q, rng.normal(scale=3, size=(k, model.n)), rng.normal(scale=5, size=(k, model.n))


@pytest.mark.parametrize("name", MODELS)
def test_same_numbers_as_the_array_calls_bit_for_bit(name, rng):
    model = MODELS[name]
    arm = OneState(model)
    assert arm.compile().startswith("compiled by numba") and arm.compiled
    for q, qd, qdd in zip(*states(model, rng, 50)):
        parts = arm.split(q.tolist(), qd.tolist(), qdd.tolist())
        total = arm.total(q.tolist(), qd.tolist(), qdd.tolist())
        s = split_torques(model, q, qd, qdd)
        for field in Parts._fields:
            got = getattr(parts, field)
            assert type(got) is tuple and len(got) == model.n and all(type(x) is float for x in got)
            assert got == tuple(getattr(s, field).tolist()), field      # every bit
        assert total == tuple(inverse_dynamics(model, q, qd, qdd).tolist())
        np.testing.assert_allclose(total, parts.total, rtol=1e-12, atol=1e-12)   # two passes, rounding
        # a list of plain Python floats is what the node hands over; a tuple works the same
        assert arm.total(tuple(q.tolist()), tuple(qd.tolist()), tuple(qdd.tolist())) == total


@pytest.mark.parametrize("name", MODELS)
def test_agrees_with_the_reports_lagrange_euler_terms(name, rng):
    """An independent formulation (eqs. 7, 16, 10), not the same kernels."""
    model = MODELS[name]
    arm = OneState(model)
    q, qd, qdd = states(model, rng, 5)
    le = split_torques(model, q, qd, qdd, method="le")
    for k in range(5):
        parts = arm.split(q[k].tolist(), qd[k].tolist(), qdd[k].tolist())
        for field in Parts._fields:
            np.testing.assert_allclose(getattr(parts, field), getattr(le, field)[k], rtol=1e-9, atol=1e-9,
                                       err_msg=field)


def test_a_payload_enters_through_the_shared_kernels(rng):
    bare = load_model("puma560")
    loaded = bare.with_payload(2.0, com=(0.0, 0.0, 0.1))
    q, qd, qdd = (x[0].tolist() for x in states(bare, rng, 1))
    a, b = OneState(bare), OneState(loaded)
    assert a._split is b._split                     # one kernel for the structure, payload as inputs
    assert a.total(q, qd, qdd) != b.total(q, qd, qdd)
    assert b.total(q, qd, qdd) == tuple(inverse_dynamics(loaded, np.array(q), np.array(qd), np.array(qdd)))


def test_reports_whether_it_is_compiled(monkeypatch):
    monkeypatch.setenv("LEDYN_JIT", "auto")
    base = load_model("planar2")
    # another gravity: a structure no other test has traced, so its kernels are fresh
    model = dataclasses.replace(base, gravity=np.array([0.0, -9.5, -1.0]))
    arm = OneState(model)
    assert not arm.compiled and arm.status == "not compiled"
    monkeypatch.setenv("LEDYN_JIT", "off")
    assert arm.compile() == "off (LEDYN_JIT=off)" and not arm.compiled
    monkeypatch.setenv("LEDYN_JIT", "auto")
    status = arm.compile()
    assert status.startswith("compiled by numba") and arm.status == status and arm.compiled
    assert OneState(model).compiled                 # the same kernels, for another caller
