"""Identities between algorithms and terms, on random states, for both arms, with and without payloads."""
import numpy as np
import pytest

from ledyn_ros.dynamics import (StateError, coriolis_tensor, gravity_vector, inertia_matrix, inverse_dynamics,
                                link_transforms, load_model, split_torques)
from ledyn_ros.dynamics.lagrange_euler import P_i, P_ij, P_ijk, delta_matrices

ARMS = ["stanford", "puma560"]


def variants():
    for arm in ARMS:
        base = load_model(arm)
        yield f"{arm}", base
        yield f"{arm}+paper1kg", base.with_payload(1.0, payload_model="paper")
        yield f"{arm}+body2kg", base.with_payload(2.0, com=(0.02, -0.01, 0.06),
                                                  inertia=np.diag([2e-3, 3e-3, 1.5e-3]))


MODELS = dict(variants())


def random_state(model, rng, N=None):
    shape = (model.n,) if N is None else (N, model.n)
    q = rng.uniform(-np.pi, np.pi, size=shape)
    q[..., model.prismatic] = rng.uniform(0.3, 1.2, size=q[..., model.prismatic].shape)
    return q, rng.normal(scale=2.0, size=shape), rng.normal(scale=3.0, size=shape)


def rel_close(a, b, rtol=1e-9):
    scale = max(np.abs(b).max(), 1.0)
    assert np.abs(a - b).max() <= rtol * scale, (np.abs(a - b).max(), scale)


@pytest.mark.parametrize("name", MODELS)
def test_parts_sum_to_total_and_le_equals_ne(name, rng):
    model = MODELS[name]
    q, qd, qdd = random_state(model, rng, N=50)
    ne = split_torques(model, q, qd, qdd, method="ne")
    le = split_torques(model, q, qd, qdd, method="le")
    np.testing.assert_allclose(ne.inertial + ne.coriolis + ne.gravity, ne.total, rtol=1e-13, atol=1e-12)
    for part in ("inertial", "coriolis", "gravity", "total"):
        rel_close(getattr(ne, part), getattr(le, part))


@pytest.mark.parametrize("name", MODELS)
def test_single_state_equals_batch_row(name, rng):
    model = MODELS[name]
    q, qd, qdd = random_state(model, rng, N=7)
    batch = split_torques(model, q, qd, qdd)
    for k in range(7):
        one = split_torques(model, q[k], qd[k], qdd[k])
        np.testing.assert_allclose(one.total, batch.total[k], rtol=1e-13, atol=1e-12)
        np.testing.assert_allclose(one.coriolis, batch.coriolis[k], rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize("name", MODELS)
def test_total_alone_equals_the_splits_total(name, rng):
    """inverse_dynamics (one RNEA pass, its own kernel) against split_torques' total, one state
    and a batch across chunk boundaries."""
    import ledyn_ros.dynamics.newton_euler as ne
    model = MODELS[name]
    q, qd, qdd = random_state(model, rng, N=23)
    split = split_torques(model, q, qd, qdd)
    batch = inverse_dynamics(model, q, qd, qdd)
    assert batch.shape == (23, model.n)
    rel_close(batch, split.total, rtol=1e-13)
    for k in range(23):
        one = inverse_dynamics(model, q[k], qd[k], qdd[k])
        assert one.shape == (model.n,)
        rel_close(one, split.total[k], rtol=1e-13)
    ne_chunk = ne.CHUNK
    try:
        ne.CHUNK = 5
        np.testing.assert_array_equal(inverse_dynamics(model, q, qd, qdd), batch)
    finally:
        ne.CHUNK = ne_chunk


def test_total_alone_validates_like_the_split():
    model = MODELS["puma560"]
    z = np.zeros(model.n)
    with pytest.raises(StateError, match="qd"):
        inverse_dynamics(model, z, np.full(model.n, np.nan), z)
    with pytest.raises(StateError, match="shape"):
        inverse_dynamics(model, z, z, np.zeros((2, model.n)))
    np.testing.assert_allclose(inverse_dynamics(model, z.tolist(), z, z), split_torques(model, z, z, z).total,
                               rtol=1e-13)


def test_batch_chunk_boundaries(monkeypatch, rng):
    import ledyn_ros.dynamics.newton_euler as ne
    model = MODELS["puma560"]
    q, qd, qdd = random_state(model, rng, N=23)
    whole = split_torques(model, q, qd, qdd)
    monkeypatch.setattr(ne, "CHUNK", 5)          # 23 = 4 full chunks and a partial one
    chunked = split_torques(model, q, qd, qdd)
    np.testing.assert_array_equal(whole.total, chunked.total)


@pytest.mark.parametrize("name", MODELS)
def test_inertia_matrix_symmetric_positive_definite(name, rng):
    model = MODELS[name]
    for _ in range(20):
        q, _, _ = random_state(model, rng)
        D = inertia_matrix(model, q)
        np.testing.assert_allclose(D, D.T, rtol=0, atol=1e-13)
        assert np.linalg.eigvalsh(D).min() > 0


@pytest.mark.parametrize("name", MODELS)
def test_inertia_matrix_from_ne_columns(name, rng):
    """D(q) of eq. (7) equals the Newton-Euler inertial part for unit accelerations."""
    model = MODELS[name]
    q, _, _ = random_state(model, rng)
    eye = np.eye(model.n)
    cols = split_torques(model, np.tile(q, (model.n, 1)), np.zeros_like(eye), eye).inertial
    rel_close(inertia_matrix(model, q), cols.T, rtol=1e-12)


@pytest.mark.parametrize("name", MODELS)
def test_christoffel_relation_and_power_balance(name, rng):
    """∂D_ij/∂q_k = P_ijk + P_jik, hence q̇ᵀ(Ḋ − 2C)q̇ = 0, i.e. d/dt ½q̇ᵀDq̇ = q̇ᵀ(F − G)."""
    model = MODELS[name]
    q, qd, qdd = random_state(model, rng)
    C = coriolis_tensor(model, q)
    h = 1e-6
    for k in range(model.n):
        e = np.zeros(model.n)
        e[k] = h
        dD = (inertia_matrix(model, q + e) - inertia_matrix(model, q - e)) / (2 * h)
        np.testing.assert_allclose(dD, C[:, :, k] + C[:, :, k].T, rtol=0,
                                   atol=1e-7 * max(1.0, np.abs(dD).max()))
    # power balance along the trajectory q(t) = q + t qd + t²/2 qdd, at t = 0
    D = inertia_matrix(model, q)
    Ddot = (inertia_matrix(model, q + h * qd) - inertia_matrix(model, q - h * qd)) / (2 * h)
    kinetic_rate = qd @ D @ qdd + 0.5 * qd @ Ddot @ qd
    s = split_torques(model, q, qd, qdd)
    power = qd @ (s.total - s.gravity)
    assert kinetic_rate == pytest.approx(power, rel=1e-7, abs=1e-7)


def potential_energy(model, q):
    H = link_transforms(model, q)
    V = 0.0
    for l, link in enumerate(model.links):
        com = H[l, :3, :3] @ link.com + H[l, :3, 3]
        V -= link.mass * model.gravity @ com
    return V


@pytest.mark.parametrize("name", MODELS)
def test_gravity_is_gradient_of_potential(name, rng):
    model = MODELS[name]
    q, _, _ = random_state(model, rng)
    h = 1e-6
    grad = np.array([(potential_energy(model, q + h * e) - potential_energy(model, q - h * e)) / (2 * h)
                     for e in np.eye(model.n)])
    np.testing.assert_allclose(gravity_vector(model, q), grad, rtol=1e-7, atol=1e-7)


@pytest.mark.parametrize("name", MODELS)
def test_gravity_equals_total_at_rest(name, rng):
    model = MODELS[name]
    q, _, _ = random_state(model, rng)
    z = np.zeros(model.n)
    s = split_torques(model, q, z, z)
    np.testing.assert_allclose(s.total, s.gravity, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.inertial, 0.0, atol=1e-12)
    np.testing.assert_allclose(s.coriolis, 0.0, atol=1e-12)


@pytest.mark.parametrize("arm", ARMS)
def test_report_symmetries_of_P_ijk(arm, rng):
    """The report's two symmetries (§3.2): P_ijk = P_ikj, and P_ijk = −P_kji for i, k ≥ j; hence
    P_iji = P_iij = 0 for i ≥ j (21 structural zeros for six joints)."""
    model = load_model(arm)
    q, _, _ = random_state(model, rng)
    C = coriolis_tensor(model, q)
    n = model.n
    np.testing.assert_allclose(C, np.swapaxes(C, 1, 2), atol=1e-12)
    for i in range(n):
        for j in range(n):
            for k in range(n):
                if i >= j and k >= j:
                    assert C[i, j, k] == pytest.approx(-C[k, j, i], abs=1e-12)
    zeros = sum(1 for i in range(n) for j in range(i + 1))
    assert zeros == 21
    for i in range(n):
        for j in range(i + 1):
            assert abs(C[i, j, i]) < 1e-12 and abs(C[i, i, j]) < 1e-12


@pytest.mark.parametrize("arm", ARMS)
def test_eq14_is_exact_only_with_j_le_k(arm, rng):
    """With the factors in the order j ≤ k, eq. (14) gives the exact Coriolis part; taking
    Δ_j Δ_k for every (j, k) — the approximation of eq. (13) applied blindly — does not."""
    model = load_model(arm)
    q, qd, qdd = random_state(model, rng)
    t = delta_matrices(model, q)
    Dl = t.Delta
    W = np.einsum("ljab,lkbc->ljkac", Dl[..., :3], Dl)                      # Δ_j Δ_k for all j, k
    blind = np.einsum("ljkab,lbc,liac->ijk", W, model.J, Dl)
    exact = P_ijk(model, t)
    ne = split_torques(model, q, qd, qdd).coriolis
    np.testing.assert_allclose(np.einsum("ijk,j,k->i", exact, qd, qd), ne, rtol=1e-9, atol=1e-9)
    assert np.abs(np.einsum("ijk,j,k->i", blind, qd, qd) - ne).max() > 1e-3


@pytest.mark.parametrize("arm", ARMS)
def test_eq2_force_from_terms(arm, rng):
    """F_i = Σ P_ij q̈_j + Σ P_ijk q̇_j q̇_k + P_i (eq. 2), built from the report's terms by hand."""
    model = load_model(arm)
    q, qd, qdd = random_state(model, rng)
    t = delta_matrices(model, q)
    F = P_ij(model, t) @ qdd + np.einsum("ijk,j,k->i", P_ijk(model, t), qd, qd) + P_i(model, t)
    np.testing.assert_allclose(F, split_torques(model, q, qd, qdd).total, rtol=1e-9, atol=1e-9)


def test_pseudo_inertia_diagonal_form_of_report():
    """With zero products of inertia, ^lJ's diagonal is ((−Ixx+Iyy+Izz)/2, …) + m r r (after eq. 5)."""
    from ledyn_ros.dynamics import pseudo_inertia
    Ixx, Iyy, Izz, m = 0.13, 0.524, 0.539, 17.4
    J = pseudo_inertia(m, [0, 0, 0], np.diag([Ixx, Iyy, Izz]))
    np.testing.assert_allclose(np.diag(J), [(-Ixx + Iyy + Izz) / 2, (Ixx - Iyy + Izz) / 2,
                                            (Ixx + Iyy - Izz) / 2, m])
    J = pseudo_inertia(m, [0.068, 0.006, -0.016], np.diag([Ixx, Iyy, Izz]))
    np.testing.assert_allclose(J[:3, 3], m * np.array([0.068, 0.006, -0.016]))


@pytest.mark.parametrize("arm", ARMS)
def test_paper_payload_scales_last_pseudo_inertia(arm):
    """Eq. (18): J_n' = (m_n + m_load)/m_n · J_n; the other links are untouched."""
    base = load_model(arm)
    loaded = base.with_payload(2.0, payload_model="paper")
    mn = base.links[-1].mass
    np.testing.assert_allclose(loaded.J[-1], base.J[-1] * (mn + 2.0) / mn, rtol=1e-13)
    np.testing.assert_array_equal(loaded.J[:-1], base.J[:-1])
    assert loaded.links[-1].mass == pytest.approx(mn + 2.0)


def test_rigid_payload_is_parallel_axis_sum(rng):
    base = load_model("puma560")
    com = np.array([0.01, 0.02, 0.1])
    I = np.diag([1e-3, 2e-3, 3e-3])
    loaded = base.with_payload(1.5, com=com, inertia=I)
    last = base.links[-1]
    m = last.mass + 1.5
    c = (last.mass * last.com + 1.5 * com) / m
    def shift(mass, r):
        return mass * (r @ r * np.eye(3) - np.outer(r, r))
    I_expect = last.inertia + shift(last.mass, last.com - c) + I + shift(1.5, com - c)
    np.testing.assert_allclose(loaded.links[-1].com, c, rtol=1e-13)
    np.testing.assert_allclose(loaded.links[-1].inertia, I_expect, rtol=1e-12, atol=1e-15)
    # replacing, not stacking: a second with_payload starts from the bare arm
    again = loaded.with_payload(1.5, com=com, inertia=I)
    np.testing.assert_allclose(again.J, loaded.J)
    assert loaded.without_payload().links == base.links


def test_payload_changes_only_through_new_model(rng):
    base = load_model("stanford")
    q, qd, qdd = random_state(base, rng)
    before = split_torques(base, q, qd, qdd).total.copy()
    heavy = base.with_payload(2.0)
    assert not np.allclose(split_torques(heavy, q, qd, qdd).total, before)
    np.testing.assert_array_equal(split_torques(base, q, qd, qdd).total, before)
