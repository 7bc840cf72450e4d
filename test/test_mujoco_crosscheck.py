"""Independent-library check of the dynamics core: MuJoCo, built from the URDF export, against
``split_torques`` -- the total (mj_inverse) and each part (mass matrix, bias forces) -- to 1e-9
relative, for every model in config/, bare and with payloads attached both ways (in place and by
rebuilding the MuJoCo model)."""
import mujoco
import numpy as np
import pytest

from ledyn_ros.dynamics import available_models, load_model, split_torques
from ledyn_ros.sim import build_sim_model
from ledyn_ros.sim.mjmodel import SimModelError

RTOL = 1e-9
MODELS = ["puma560", "stanford", "planar2"]


def _states(model, rng, count):
    lo = np.array([j.lower for j in model.joints])
    hi = np.array([j.upper for j in model.joints])
    for _ in range(count):
        q = rng.uniform(-np.pi, np.pi, model.n)
        fin = np.isfinite(lo) & np.isfinite(hi)
        q[fin] = rng.uniform(lo[fin], hi[fin])
        yield q, rng.uniform(-3, 3, model.n), rng.uniform(-5, 5, model.n)


def _unconstrained(sm):
    sm.mj.opt.disableflags |= mujoco.mjtDisableBit.mjDSBL_CONSTRAINT   # limits play no part here
    return mujoco.MjData(sm.mj)


def _rel(a, b):
    return np.abs(a - b).max() / max(np.abs(b).max(), 1e-12)


def _mujoco_parts(sm, d, q, qd, qdd):
    """inertial = M qdd, coriolis = bias(q, qd) - bias(q, 0), gravity = bias(q, 0), total = mj_inverse."""
    a = sm.dof_adr
    sm.set_state(d, q, np.zeros(sm.n))
    grav = np.array(d.qfrc_bias[a])
    M = np.zeros((sm.mj.nv, sm.mj.nv))
    mujoco.mj_fullM(sm.mj, d, M)
    M = M[np.ix_(a, a)]
    sm.set_state(d, q, qd)
    cor = np.array(d.qfrc_bias[a]) - grav
    total = sm.inverse(d, q, qd, qdd)
    return M @ qdd, cor, grav, total


def test_all_config_models_are_covered():
    assert set(MODELS) <= set(available_models())


@pytest.mark.parametrize("name", MODELS)
def test_mujoco_matches_core_total_and_parts(name):
    model = load_model(name)
    sm = build_sim_model(model)
    d = _unconstrained(sm)
    rng = np.random.default_rng(1)
    for q, qd, qdd in _states(model, rng, 100):
        ref = split_torques(model, q, qd, qdd)
        ine, cor, grav, total = _mujoco_parts(sm, d, q, qd, qdd)
        assert _rel(total, ref.total) < RTOL
        scale = np.abs(ref.total).max()
        for mine, theirs in ((ine, ref.inertial), (cor, ref.coriolis), (grav, ref.gravity)):
            assert np.abs(mine - theirs).max() < RTOL * max(scale, np.abs(theirs).max())


@pytest.mark.parametrize("name", MODELS)
def test_a_wrong_parameter_is_seen(name):
    """The check can fail: 1 % more mass on the heaviest link shows far above the tolerance."""
    model = load_model(name)
    sm = build_sim_model(model)
    b = sm.mj.body(model.links[int(np.argmax([l.mass for l in model.links]))].name).id
    sm.mj.body_mass[b] *= 1.01
    d = _unconstrained(sm)
    q, qd, qdd = next(_states(model, np.random.default_rng(2), 1))
    assert _rel(sm.inverse(d, q, qd, qdd), split_torques(model, q, qd, qdd).total) > 1e3 * RTOL


def _random_payload(rng):
    A = rng.normal(size=(3, 3))
    S = A @ A.T * 1e-3 + np.eye(3) * 1e-4          # a second moment (PSD) ...
    I = np.trace(S) * np.eye(3) - S                 # ... gives a physical inertia about the COM
    return float(rng.uniform(0.2, 3.0)), rng.uniform(-0.1, 0.1, 3), I


@pytest.mark.parametrize("name", MODELS)
def test_payload_in_place_and_rebuilt_match_core(name):
    model = load_model(name)
    rng = np.random.default_rng(3)
    in_place = build_sim_model(model)
    d1 = _unconstrained(in_place)
    for _ in range(3):
        mass, com, inertia = _random_payload(rng)
        loaded = model.with_payload(mass, com=com, inertia=inertia)
        in_place.set_payload(mass, com, inertia)             # replaces the previous payload
        rebuilt = build_sim_model(model, payload=(mass, com, inertia))
        d2 = _unconstrained(rebuilt)
        for q, qd, qdd in _states(model, rng, 30):
            ref = split_torques(loaded, q, qd, qdd).total
            assert _rel(in_place.inverse(d1, q, qd, qdd), ref) < RTOL
            assert _rel(rebuilt.inverse(d2, q, qd, qdd), ref) < RTOL
    # taking it off gives the bare arm back
    in_place.set_payload(0.0)
    assert in_place.payload is None
    for q, qd, qdd in _states(model, rng, 10):
        assert _rel(in_place.inverse(d1, q, qd, qdd), split_torques(model, q, qd, qdd).total) < RTOL


@pytest.mark.parametrize("name", ["puma560", "stanford"])
def test_point_mass_and_paper_payload(name):
    """A point mass (zero inertia) both ways, and the report's eq. 18 load as its equivalent rigid body
    (mass m at the last link's COM, inertia m/m_n times the last link's)."""
    model = load_model(name)
    rng = np.random.default_rng(4)
    last = model.links[-1]
    for kind, payload in (("rigid_body", (2.0, np.array([0.0, 0.0, 0.1]), np.zeros((3, 3)))),
                          ("paper", (1.0, last.com, last.inertia * (1.0 / last.mass)))):
        loaded = (model.with_payload(*payload, payload_model="rigid_body") if kind == "rigid_body"
                  else model.with_payload(1.0, payload_model="paper"))
        in_place = build_sim_model(model)
        in_place.set_payload(*payload)
        rebuilt = build_sim_model(model, payload=payload)
        d1, d2 = _unconstrained(in_place), _unconstrained(rebuilt)
        for q, qd, qdd in _states(model, rng, 30):
            ref = split_torques(loaded, q, qd, qdd).total
            assert _rel(in_place.inverse(d1, q, qd, qdd), ref) < RTOL
            assert _rel(rebuilt.inverse(d2, q, qd, qdd), ref) < RTOL


def test_regularization_is_recorded_and_only_where_needed():
    assert any("link_1" in n and "mass" in n for n in build_sim_model("puma560").notes)
    assert build_sim_model("stanford").notes == []
    notes = build_sim_model("planar2").notes
    assert len(notes) == 2 and all("principal moment" in n for n in notes)


def test_gravity_timestep_and_no_extras():
    sm = build_sim_model("planar2", timestep=5e-4, integrator="implicitfast")
    assert np.allclose(sm.mj.opt.gravity, [0.0, -9.81, 0.0])
    assert sm.mj.opt.timestep == 5e-4
    assert sm.mj.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert not np.any(sm.mj.dof_damping) and not np.any(sm.mj.dof_armature)
    assert not np.any(sm.mj.dof_frictionloss)
    sm = build_sim_model("planar2", damping=[0.5, 0.25])
    assert np.allclose(sm.mj.dof_damping, [0.5, 0.25])


@pytest.mark.parametrize("kwargs", [dict(timestep=0.0), dict(timestep=float("nan")),
                                    dict(integrator="verlet"), dict(damping=[1.0]),
                                    dict(damping=-1.0), dict(payload=(-1.0,)),
                                    dict(payload=(1.0, (0, 0, 0), np.diag([1.0, 1.0, 3.0])))])
def test_bad_options_are_refused(kwargs):
    with pytest.raises(SimModelError):
        build_sim_model("planar2", **kwargs)


@pytest.mark.parametrize("payload", [(float("nan"),), (-0.5,), (1.0, (0, float("inf"), 0)),
                                     (1.0, (0, 0, 0), [[1, 2, 0], [0, 1, 0], [0, 0, 1]])])
def test_bad_payload_in_place_keeps_the_last_good_one(payload):
    sm = build_sim_model("puma560")
    sm.set_payload(1.0, (0, 0, 0.05))
    mass_before = float(sm.mj.body_mass[sm.last_body])
    with pytest.raises(SimModelError):
        sm.set_payload(*payload)
    assert sm.mj.body_mass[sm.last_body] == mass_before and sm.payload[0] == 1.0


def test_a_rebuilt_payload_cannot_be_doubled_in_place():
    sm = build_sim_model("puma560", payload=(1.0, (0, 0, 0.05), None))
    with pytest.raises(SimModelError):
        sm.set_payload(2.0)
