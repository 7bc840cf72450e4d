"""The simulated arm without ROS: PD + feed-forward law, references, bad commands, trajectories."""
import numpy as np
import pytest

from ledyn_ros.dynamics import load_model, split_torques
from ledyn_ros.sim import CommandRejected, SimArm, SinusoidTrajectory, build_sim_model


def _track(name, speed, mode, payload=None, seconds=3.0, dt_ref=0.005):
    """RMS tracking error per joint after the ramp, with feed-forward from the core."""
    model = load_model(name)
    ff_model = model if payload is None else model.with_payload(*payload)
    sm = build_sim_model(model)
    tr = SinusoidTrajectory(model, speed_scale=speed, ramp_time=1.0)
    arm = SimArm(sm, q0=tr.sample(0.0)[0])
    if payload is not None:
        arm.set_payload(*payload)
    per = int(round(dt_ref / sm.mj.opt.timestep))
    errs = []
    while arm.time < seconds:
        t = arm.time
        q, qd, qdd = tr.sample(t)
        arm.set_reference(model.joint_names, q, qd, qdd, t)
        parts = split_torques(ff_model, q, qd, qdd)
        arm.set_feedforward({"all": parts.total, "no_coriolis": parts.without_coriolis(),
                             "none": np.zeros(model.n)}[mode], t)
        arm.step(per)
        if arm.time > 1.0:
            errs.append(arm.tracking_error()[0])
    return np.sqrt(np.mean(np.square(errs), axis=0))


@pytest.mark.parametrize("name", ["puma560", "stanford"])
def test_full_feedforward_tracks_better_than_without_coriolis(name):
    payload = (1.0, (0.0, 0.0, 0.05), np.eye(3) * 1e-3)
    full = _track(name, 2.0, "all", payload)
    no_cor = _track(name, 2.0, "no_coriolis", payload)
    none = _track(name, 2.0, "none", payload)
    assert full.max() < 5e-3                      # rad or m
    assert np.linalg.norm(no_cor) > 3 * np.linalg.norm(full)
    assert np.linalg.norm(none) > np.linalg.norm(no_cor)


def test_gravity_feedforward_holds_the_arm_still():
    """Zero gains, feed-forward = the core's gravity torques: MuJoCo's arm must not move."""
    model = load_model("puma560")
    q0 = np.array([0.3, -0.6, 0.9, 0.2, -0.4, 0.1])
    arm = SimArm(build_sim_model(model), kp=0.0, kd=0.0, q0=q0)
    g = split_torques(model, q0, np.zeros(6), np.zeros(6)).gravity
    for _ in range(500):
        arm.set_feedforward(g)
        arm.step(1)
    q, qd = arm.state()
    assert np.abs(q - q0).max() < 1e-9 and np.abs(qd).max() < 1e-8
    # and without it, it falls
    arm2 = SimArm(build_sim_model(model), kp=0.0, kd=0.0, q0=q0)
    arm2.step(500)
    assert np.abs(arm2.state()[0] - q0).max() > 1e-2


def test_reference_by_name_in_any_order_with_extra_joints():
    model = load_model("planar2")
    arm = SimArm(build_sim_model(model))
    arm.set_reference(["gripper", "elbow", "shoulder"], [9.0, 0.2, 0.1], [0.0, 2.0, 1.0], [], t=0.0)
    q, qd = arm.reference_at(0.0)
    assert np.allclose(q, [0.1, 0.2]) and np.allclose(qd, [1.0, 2.0])
    q, qd = arm.reference_at(0.01)                        # extrapolated with its own velocity
    assert np.allclose(q, [0.11, 0.22])
    q, qd = arm.reference_at(5.0)                         # too old: holds, zero velocity
    assert np.allclose(qd, 0.0) and np.allclose(q, [0.1 + 0.1, 0.2 + 0.2])


@pytest.mark.parametrize("args,reason", [
    ((["shoulder"], [0.1]), "reference_names"),
    ((["shoulder", "elbow"], [0.1]), "reference_length"),
    ((["shoulder", "elbow"], [0.1, 0.2], [1.0]), "reference_length"),
    ((["shoulder", "elbow"], [0.1, float("nan")]), "reference_nonfinite"),
    ((["shoulder", "shoulder"], [0.1, 0.2]), "reference_names"),
    (([], [0.1, 0.2, 0.3]), "reference_length"),
    ((["shoulder", "elbow"], ["a", "b"]), "reference_type"),
])
def test_bad_references_are_rejected_and_counted(args, reason):
    arm = SimArm(build_sim_model("planar2"))
    arm.set_reference(["shoulder", "elbow"], [0.5, 0.5])
    with pytest.raises(CommandRejected) as exc:
        arm.set_reference(*args)
    assert exc.value.reason == reason and arm.rejected[reason] == 1
    assert np.allclose(arm.ref[0], [0.5, 0.5])            # the last good reference stays


@pytest.mark.parametrize("values,reason", [([1.0], "feedforward_length"), ([1.0, 2.0, 3.0], "feedforward_length"),
                                           ([1.0, float("inf")], "feedforward_nonfinite"),
                                           (["x", 1.0], "feedforward_type")])
def test_bad_feedforward_is_rejected_and_counted(values, reason):
    arm = SimArm(build_sim_model("planar2"))
    arm.set_feedforward([1.0, 2.0])
    with pytest.raises(CommandRejected) as exc:
        arm.set_feedforward(values)
    assert exc.value.reason == reason and arm.rejected[reason] == 1
    assert np.allclose(arm.ff, [1.0, 2.0])


def test_stale_feedforward_is_dropped():
    arm = SimArm(build_sim_model("planar2"), kp=0.0, kd=0.0, ff_timeout=0.05)
    arm.set_feedforward([3.0, -2.0])
    arm.step(1)
    assert np.allclose(arm.applied, [3.0, -2.0])
    arm.step(60)
    assert np.allclose(arm.applied, [0.0, 0.0])


def test_effort_clipping_and_default_gains_scale_with_inertia():
    arm = SimArm(build_sim_model("puma560"), max_effort=5.0)
    assert arm.kp[0] > 100 * arm.kp[5] > 0             # the wrist is far lighter than the base
    arm.set_reference([], np.full(6, 1.0))
    arm.step(1)
    assert np.abs(arm.applied).max() <= 5.0 and np.isclose(np.abs(arm.applied).max(), 5.0)


def test_bad_payload_is_rejected_and_counted():
    arm = SimArm(build_sim_model("puma560"))
    with pytest.raises(CommandRejected):
        arm.set_payload(-1.0)
    assert arm.rejected["payload"] == 1


# ---- trajectories ----------------------------------------------------------------------------
@pytest.mark.parametrize("name", ["puma560", "stanford", "planar2"])
def test_trajectory_derivatives_limits_and_ramp(name):
    model = load_model(name)
    tr = SinusoidTrajectory(model, speed_scale=2.5, ramp_time=0.8)
    q0, qd0, qdd0 = tr.sample(0.0)
    assert np.allclose(q0, tr.home) and np.allclose(qd0, 0) and np.allclose(qdd0, 0)
    h = 1e-6
    for t in (0.3, 0.8, 1.7, 4.2):
        q, qd, qdd = tr.sample(t)
        qp, qdp, _ = tr.sample(t + h)
        qm, qdm, _ = tr.sample(t - h)
        assert np.allclose((qp - qm) / (2 * h), qd, atol=1e-5)
        assert np.allclose((qdp - qdm) / (2 * h), qdd, atol=1e-4)
    lo = np.array([j.lower for j in model.joints])
    hi = np.array([j.upper for j in model.joints])
    qs = np.array([tr.sample(t)[0] for t in np.linspace(0, 30, 3001)])
    assert np.all(qs >= lo) and np.all(qs <= hi)
    assert np.all(tr.amplitude > 0)


def test_stanford_prismatic_joint_moves_in_metres_inside_its_travel():
    tr = SinusoidTrajectory(load_model("stanford"))
    assert 0.305 < tr.home[2] - tr.amplitude[2] and tr.home[2] + tr.amplitude[2] < 1.27
    assert np.isclose(tr.amplitude[2], 0.1)


def test_speed_change_keeps_position_continuous():
    tr = SinusoidTrajectory(load_model("puma560"), speed_scale=1.0, ramp_time=0.0)
    q_before, qd_before, _ = tr.sample(2.0)
    tr.set_speed_scale(3.0, 2.0)
    q_after, qd_after, _ = tr.sample(2.0)
    assert np.allclose(q_before, q_after)
    assert np.allclose(qd_after, 3.0 * qd_before)
    with pytest.raises(ValueError):
        tr.set_speed_scale(float("nan"), 3.0)


@pytest.mark.parametrize("kwargs", [dict(home=[0.0] * 5), dict(amplitude=[float("nan")] * 6),
                                    dict(ramp_time=-1.0), dict(speed_scale=-2.0),
                                    dict(home=[10.0] * 6)])
def test_bad_trajectory_options(kwargs):
    model = load_model("puma560")
    if "home" in kwargs and kwargs["home"] == [10.0] * 6:
        model = load_model("stanford")                  # has a finite prismatic travel
    with pytest.raises(ValueError):
        SinusoidTrajectory(model, **kwargs)


def test_divergence_is_reported_and_reset_recovers():
    arm = SimArm(build_sim_model("puma560"), kp=1e9, kd=1e7)      # far too stiff for 1 ms
    arm.set_reference([], np.full(6, 0.5))
    with pytest.raises(FloatingPointError):
        arm.step(200)
    arm.reset(np.zeros(6))
    arm.kp, arm.kd = np.full(6, 1.0), np.full(6, 0.1)
    arm.step(10)
    q, qd = arm.state()
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(qd))


def test_the_sims_clock_never_goes_back_across_a_divergence_and_reset():
    """MuJoCo's own reset on a blow-up sets its clock to 0; the arm's time (the stamps' source) goes
    on instead: one step further at the failing step, then on from there."""
    arm = SimArm(build_sim_model("puma560"))                       # stable, derived gains
    arm.set_reference([], np.full(6, 0.5))
    dt = arm.sim.mj.opt.timestep
    arm.step(300)
    t_ok = arm.time
    assert t_ok == pytest.approx(300 * dt, abs=1e-12)
    arm.kp, arm.kd = np.full(6, 1e9), np.full(6, 1e7)             # far too stiff for 1 ms
    with pytest.raises(FloatingPointError):
        arm.step(200)
    assert arm.time > t_ok
    t_fail = arm.time
    arm.reset(np.zeros(6))
    assert arm.time == t_fail
    arm.kp, arm.kd = np.full(6, 1.0), np.full(6, 0.1)
    arm.step(5)
    assert arm.time == pytest.approx(t_fail + 5 * dt, abs=1e-12)


def test_trajectory_with_duration_fades_out_to_rest_at_home():
    tr = SinusoidTrajectory(load_model("puma560"), speed_scale=2.0, ramp_time=0.5, duration=3.0)
    for t in (3.0, 3.5, 10.0):
        q, qd, qdd = tr.sample(t)
        assert np.allclose(q, tr.home) and np.allclose(qd, 0) and np.allclose(qdd, 0)
    h = 1e-6
    for t in (0.2, 1.5, 2.7):
        q, qd, qdd = tr.sample(t)
        assert np.allclose((tr.sample(t + h)[0] - tr.sample(t - h)[0]) / (2 * h), qd, atol=1e-5)
        assert np.allclose((tr.sample(t + h)[1] - tr.sample(t - h)[1]) / (2 * h), qdd, atol=1e-4)
    with pytest.raises(ValueError):
        SinusoidTrajectory(load_model("puma560"), ramp_time=1.0, duration=1.5)


def test_sim_and_tracking_import_no_ros():
    import subprocess
    import sys
    code = ("import sys, ledyn_ros.sim, ledyn_ros.analysis.tracking; "
            "bad = [m for m in ('rclpy', 'rerun', 'sensor_msgs', 'matplotlib') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
