"""ledyn_identify end to end on truth bags (ledyn_ros/identify/simulate.py): a UR5 whose inertials
are 30 % off the description, with viscous and Coulomb friction and torque noise, recorded as
``ros2 bag record`` writes (rosbags; MCAP and SQLite3; joints reversed, an extra joint). The truth
is known only here; the identified URDF must predict held-out torques of the truth within 1 % of
each joint's RMS torque, be physically consistent at ≤ 1.05x the unconstrained error, beat the
nominal description ≥ 5x, and load in the core and in Pinocchio. Bad data are refused."""
from __future__ import annotations

import json
import warnings

import numpy as np
import pinocchio as pin
import pytest

from urdf_reference import description
from ledyn_ros.dynamics import inverse_dynamics, load_model
from ledyn_ros.identify import cli, simulate
from ledyn_ros.identify.base import base_parameters
from ledyn_ros.identify.data import Job, Settings, Sums, accumulate
from ledyn_ros.identify.excitation import random_trajectory
from ledyn_ros.identify.regressor import Regressor

UR5 = "ur_description/urdf/ur5_robot.urdf"
TIP = "tool0"
SECONDS, RATE, NOISE = 20.0, 500.0, 0.3


def load(text, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return load_model(text, **kw)


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    d = tmp_path_factory.mktemp("identify")
    text = description(UR5)
    truth_text = simulate.perturbed(text, 0.3, seed=3)
    truth = load(truth_text, tip=TIP)
    bags = {}
    for name, storage, seed in (("train", "mcap", 1), ("valid", "sqlite3", 2)):
        traj = random_trajectory(truth, seed=seed)
        t_ns, q, qd, tau, _ = simulate.measured(truth, traj, SECONDS, RATE, NOISE, seed=seed)
        bags[name] = simulate.write_joint_states(d / name, t_ns, truth.joint_names, q, qd, tau, storage=storage)
    (d / "nominal.urdf").write_text(text)
    (d / "bare.urdf").write_text(simulate.stripped(text))
    (d / "truth.urdf").write_text(truth_text)
    return d, truth, bags


def truth_errors(truth, identified_text, seed=77):
    """Per joint RMS error / RMS torque of a model against the truth, on held-out motion."""
    m = load(identified_text, tip=TIP)
    traj = random_trajectory(truth, seed=seed)
    q, qd, qdd = traj.at(np.arange(0.0, 20.0, 0.01))
    T = inverse_dynamics(truth, q, qd, qdd) + truth.friction_torque(qd)
    P = inverse_dynamics(m, q, qd, qdd) + m.friction_torque(qd)
    return np.sqrt(np.mean((P - T) ** 2, axis=0)) / np.sqrt(np.mean(T ** 2, axis=0))


@pytest.mark.parametrize("nominal", ["nominal.urdf", "bare.urdf"])
def test_identify_meets_the_goals(world, nominal, capsys):
    d, truth, bags = world
    out, rep = d / f"id_{nominal}", d / f"id_{nominal}.json"
    rc = cli.main([str(bags["train"]), "--model", str(d / nominal), "--tip-link", TIP, "--out", str(out),
                   "--json", str(rep), "--validate", str(bags["valid"])])
    text = capsys.readouterr().out
    assert rc == 0, text
    r = json.loads(rep.read_text())
    assert r["base_parameters"] == 36 and isinstance(r["base_parameters"], int)
    assert 1 < r["condition_number"] < 1e4
    assert set(r["rmse"]) == set(truth.joint_names)
    assert r["rmse_ratio"] <= 1.05
    assert "validation" in r and set(r["validation"]["rmse"]) == set(truth.joint_names)
    ident = out.read_text()
    err = truth_errors(truth, ident)
    assert np.all(err <= 0.01), err
    if nominal == "nominal.urdf":
        nom = truth_errors(truth, (d / nominal).read_text())
        assert np.all(nom >= 5 * err), (nom, err)
    # loads in the core with no tolerance, and in Pinocchio with the same torques
    m = load(ident, tip=TIP)
    assert all(j.damping > 0 and j.friction > 0 for j in m.joints)
    pm = pin.buildModelFromXML(ident)
    assert pm.nq == 6
    # noise estimated per joint near the filtered noise level, friction near the truth
    fr = r["friction"]
    for j in truth.joints:
        assert abs(fr[j.name]["viscous"] - j.damping) < 0.2 * j.damping + 0.1
        assert abs(fr[j.name]["coulomb"] - j.friction) < 0.2 * j.friction + 0.1
    assert "base parameters: 36 inertial" in text


def test_refuses_a_bag_without_effort_and_writes_nothing(world, tmp_path, capsys):
    d, truth, _ = world
    traj = random_trajectory(truth, seed=5)
    t_ns, q, qd, tau, _ = simulate.measured(truth, traj, 2.0, 200.0, NOISE)
    bag = simulate.write_joint_states(tmp_path / "noeffort", t_ns, truth.joint_names, q, qd, tau, with_effort=False)
    out = tmp_path / "x.urdf"
    rc = cli.main([str(bag), "--model", str(d / "nominal.urdf"), "--tip-link", TIP, "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 2 and "carry no effort" in err
    assert not out.exists() and list(tmp_path.glob(".x.urdf*")) == []


def test_refuses_model_joints_not_in_the_bag(world, tmp_path, capsys):
    d, truth, bags = world
    names = ["a", "b", "c", "d", "e", "f"]
    rc = cli.main([str(bags["train"]), "--model", str(d / "nominal.urdf"), "--tip-link", TIP,
                   "--joint-names", *names, "--out", str(tmp_path / "x.urdf")])
    err = capsys.readouterr().err
    assert rc == 2 and "are in no JointState of the bag" in err and "'a'" in err


def test_refuses_motion_that_leaves_parameters_unidentifiable(world, tmp_path, capsys):
    d, truth, _ = world
    traj = random_trajectory(truth, seed=6)
    t_ns, q, qd, tau, _ = simulate.measured(truth, traj, 6.0, 200.0, NOISE)
    q[:, 3:], qd[:, 3:] = 0.3, 0.0                   # the wrist held still: its parameters unexcited
    # the torques of that motion (the wrist still)
    traj_q = q.copy()
    qdd = np.gradient(np.gradient(traj_q, axis=0), axis=0) * 0.0
    tau = inverse_dynamics(truth, q, qd, qdd) + truth.friction_torque(qd)
    bag = simulate.write_joint_states(tmp_path / "still", t_ns, truth.joint_names, q, qd, tau)
    rc = cli.main([str(bag), "--model", str(d / "nominal.urdf"), "--tip-link", TIP, "--out", str(tmp_path / "x.urdf")])
    err = capsys.readouterr().err
    assert rc == 2 and "unidentifiable" in err and "wrist_" in err
    assert not (tmp_path / "x.urdf").exists()


def test_payload_offline(world, tmp_path, capsys):
    d, truth, _ = world
    mass, com = 2.0, (0.01, -0.02, 0.06)
    loaded = truth.with_payload(mass, com=com, inertia=np.diag([4e-3, 4e-3, 2e-3]))
    traj = random_trajectory(truth, seed=11)
    t_ns, q, qd, tau, _ = simulate.measured(loaded, traj, 30.0, RATE, NOISE, seed=4)
    bag = simulate.write_joint_states(tmp_path / "payload", t_ns, truth.joint_names, q, qd, tau)
    rep, yml = tmp_path / "p.json", tmp_path / "p.yaml"
    rc = cli.main([str(bag), "--model", str(d / "truth.urdf"), "--tip-link", TIP, "--payload",
                   "--json", str(rep), "--inertia-yaml", str(yml)])
    out = capsys.readouterr()
    assert rc == 0, out.err
    p = json.loads(rep.read_text())["payload"]
    assert p["frame"] == TIP
    assert abs(p["mass"] - mass) < 0.01 * mass
    assert np.linalg.norm(np.subtract(p["com"], com)) < 0.005
    import yaml
    y = yaml.safe_load(yml.read_text())
    assert y["header"]["frame_id"] == TIP and abs(y["inertia"]["m"] - p["mass"]) < 1e-12
    assert set(y["inertia"]) == {"m", "com", "ixx", "ixy", "ixz", "iyy", "iyz", "izz"}
    assert all(isinstance(v, float) for k, v in y["inertia"].items() if k != "com")
    assert [y["inertia"]["com"][a] for a in "xyz"] == p["com"]
    assert p["mass_std"] < 0.01 * mass


def test_sums_merge_exactly_in_any_order(world):
    d, truth, bags = world
    m = load((d / "nominal.urdf").read_text(), tip=TIP)
    reg = Regressor(m)
    job = Job(str(d / "nominal.urdf"), None, TIP, reg.friction, Settings())
    a = accumulate([bags["train"]], reg, job)
    b = accumulate([bags["valid"]], reg, job)
    both = accumulate([bags["valid"], bags["train"]], reg, job)
    ab, ba = a.merged(b), b.merged(a)
    for x in (ab, ba):
        assert x.G.values() == both.G.values() and x.b.values() == both.b.values()
        assert x.c.values() == both.c.values() and x.rows == both.rows
    assert both.samples == a.samples + b.samples > 0
    # joints reversed in the bag and an extra one: matched by name, the extra ignored
    assert simulate.EXTRA_JOINT in both.seen_joints and both.skipped == {}


def test_dh_model_yaml_out(tmp_path, capsys):
    m = load_model("puma560")
    traj = random_trajectory(m, seed=3)
    t_ns, q, qd, tau, _ = simulate.measured(m, traj, 15.0, RATE, 0.002, seed=3)   # the PUMA wrist: ~0.03 N·m RMS
    bag = simulate.write_joint_states(tmp_path / "puma", t_ns, m.joint_names, q, qd, tau)
    out = tmp_path / "puma_id.yaml"
    rc = cli.main([str(bag), "--model", "puma560", "--out", str(out), "--json", str(tmp_path / "r.json")])
    assert rc == 0, capsys.readouterr().err
    ident = load_model(out)
    assert ident.n == 6
    r = json.loads((tmp_path / "r.json").read_text())
    assert r["base_parameters"] == 36
    q2, qd2, qdd2 = traj.at(np.linspace(1, 9, 300))
    T = inverse_dynamics(m, q2, qd2, qdd2)
    rmse = np.sqrt(np.mean((inverse_dynamics(ident, q2, qd2, qdd2) - T) ** 2, axis=0))
    # the arm joints within 1 % of their RMS torque; the PUMA wrist's torques (~1e-4 N·m at joint 6)
    # are below the noise, so there: within the noise
    assert np.all(rmse[:3] < 0.01 * np.sqrt(np.mean(T[:, :3] ** 2, axis=0))), rmse
    assert np.all(rmse[3:] < 0.002), rmse


def test_split_bag_on_dask_equals_the_whole_read(world):
    """A bag cut into chunk ranges (fleet's planner) and run on 2 Dask workers gives the sums of
    the unsplit read to the rounding of the blocks' partial sums, the same samples and rows."""
    d, truth, bags = world
    m = load((d / "nominal.urdf").read_text(), tip=TIP)
    reg = Regressor(m)
    job = Job(str(d / "nominal.urdf"), None, TIP, reg.friction, Settings())
    whole = accumulate([bags["train"]], reg, job)
    split = accumulate([bags["train"]], reg, job, workers=2, target_bytes=1_000_000)
    assert split.samples == whole.samples and split.rows == whole.rows and split.messages == whole.messages
    assert len(split.sources) > 2                                    # really split
    Gw, bw, cw, _ = whole.arrays()
    Gs, bs, cs, _ = split.arrays()
    assert np.allclose(Gs, Gw, rtol=1e-12, atol=1e-12 * np.abs(Gw).max())
    assert np.allclose(bs, bw, rtol=1e-12, atol=1e-12 * np.abs(bw).max())
    # the same split in this process: the tasks, and so the sums, are the same whoever runs them
    again = accumulate([bags["train"]], reg, job, target_bytes=1_000_000)
    assert again.G.values() == split.G.values()


def test_excitation_within_limits_and_better_conditioned(world):
    from ledyn_ros.identify.excitation import condition, model_limits, optimise
    d, truth, _ = world
    reg = Regressor(truth, friction=())
    bp = base_parameters(reg)
    lim = model_limits(truth)
    start = random_trajectory(truth, harmonics=3, seed=1997, use=0.5)    # the optimiser's start
    traj, cond = optimise(reg, bp, period=10.0, harmonics=3, maxiter=8, samples=40)
    q, qd, qdd = traj.at(np.linspace(0.0, 10.0, 40, endpoint=False))
    assert np.all(q >= lim.lower - 1e-6) and np.all(q <= lim.upper + 1e-6)
    assert np.all(np.abs(qd) <= lim.velocity + 1e-6) and np.all(np.abs(qdd) <= lim.acceleration + 1e-6)
    assert condition(reg, bp, traj, samples=40) < condition(reg, bp, start, samples=40)
    assert np.isfinite(cond) and cond > 1


def test_the_same_messages_in_every_storage_give_the_same_sums(world, tmp_path):
    """rosbag2 MCAP, rosbag2 SQLite3 and ROS 1 bags of the same joint states (written with
    rosbags, test/robot_bags.py): the sums are identical, bit for bit."""
    from robot_bags import ROS1, ROS2, joint_state, write_bag
    d, truth, _ = world
    traj = random_trajectory(truth, seed=13)
    t_ns, q, qd, tau, _ = simulate.measured(truth, traj, 3.0, 500.0, NOISE, seed=13)
    names = truth.joint_names[::-1] + ["extra_joint"]
    order = list(range(truth.n))[::-1]

    def messages(store):
        for k in range(len(t_ns)):
            yield ("/joint_states", "sensor_msgs/msg/JointState",
                   joint_state(store, int(t_ns[k]), names, np.r_[q[k, order], 0.0], np.r_[qd[k, order], 0.0],
                               np.r_[tau[k, order], 0.0]), int(t_ns[k]))
    bags = [write_bag(tmp_path / "a", "mcap", messages(ROS2)), write_bag(tmp_path / "b", "sqlite3", messages(ROS2)),
            write_bag(tmp_path / "c.bag", "ros1", messages(ROS1))]
    m = load((d / "nominal.urdf").read_text(), tip=TIP)
    reg = Regressor(m)
    job = Job(str(d / "nominal.urdf"), None, TIP, reg.friction, Settings())
    sums = [accumulate([b], reg, job) for b in bags]
    assert sums[0].samples > 0 and sums[0].messages == len(t_ns)
    for s in sums[1:]:
        assert s.G.values() == sums[0].G.values() and s.b.values() == sums[0].b.values()
        assert s.rows == sums[0].rows and s.messages == sums[0].messages


def test_panda_chain_with_held_fingers(tmp_path, capsys):
    """The Panda to its hand (43 base parameters): the last body is link 7 with link 8, the hand
    and the held fingers; the identified inertial goes on link 7, the others keep theirs where the
    difference is a physical body. Held-out error vs the truth ≤ 1 %, loads in both."""
    kw = dict(root="panda_link0", tip="panda_hand")
    text = description("panda_description/urdf/panda.urdf")
    truth_text = simulate.perturbed(text, 0.3, seed=8)
    truth = load(truth_text, **kw)
    traj = random_trajectory(truth, seed=8)
    t_ns, q, qd, tau, _ = simulate.measured(truth, traj, 15.0, RATE, NOISE, seed=8)
    bag = simulate.write_joint_states(tmp_path / "panda", t_ns, truth.joint_names, q, qd, tau)
    (tmp_path / "panda.urdf").write_text(text)
    out = tmp_path / "panda_id.urdf"
    rc = cli.main([str(bag), "--model", str(tmp_path / "panda.urdf"), "--root-link", "panda_link0",
                   "--tip-link", "panda_hand", "--out", str(out), "--json", str(tmp_path / "r.json")])
    assert rc == 0, capsys.readouterr().err
    assert json.loads((tmp_path / "r.json").read_text())["base_parameters"] == 43
    ident = out.read_text()
    ident_m = load(ident, **kw)
    pin.buildModelFromXML(ident)
    q2, qd2, qdd2 = random_trajectory(truth, seed=80).at(np.arange(0.0, 20.0, 0.01))
    T = inverse_dynamics(truth, q2, qd2, qdd2) + truth.friction_torque(qd2)
    P = inverse_dynamics(ident_m, q2, qd2, qdd2) + ident_m.friction_torque(qd2)
    err = np.sqrt(np.mean((P - T) ** 2, axis=0)) / np.sqrt(np.mean(T ** 2, axis=0))
    assert np.all(err <= 0.01), err
    assert ident.startswith("<!-- ====") and ident.count("\n<!--") >= 3     # the header comments kept, one a line


def test_bags_in_object_storage_identify_as_the_local_ones(world, tmp_path, capsys, monkeypatch):
    """``ledyn_identify s3://...`` with ``--storage-options endpoint_url=...`` (moto's S3 on
    127.0.0.1): the same report, number for number, as the same bags read from disk (MCAP for
    training, SQLite3 for validation)."""
    from object_storage import AWS_UNSET, aws_test_env, moto_server
    import s3fs
    d, truth, bags = world
    for k, v in aws_test_env(tmp_path).items():
        monkeypatch.setenv(k, v)
    for k in AWS_UNSET:
        monkeypatch.delenv(k, raising=False)
    common = ["--model", str(d / "nominal.urdf"), "--tip-link", TIP]
    local_json, s3_json = tmp_path / "local.json", tmp_path / "s3.json"
    assert cli.main([str(bags["train"]), *common, "--out", str(tmp_path / "local.urdf"), "--json", str(local_json),
                     "--validate", str(bags["valid"])]) == 0
    with moto_server() as endpoint:
        fs = s3fs.S3FileSystem(endpoint_url=endpoint, skip_instance_cache=True)
        fs.mkdir("arm")
        for name in ("train", "valid"):
            fs.put(f"{bags[name]}/", f"arm/runs/{name}/", recursive=True)
        rc = cli.main(["s3://arm/runs/train", *common, "--out", str(tmp_path / "s3.urdf"), "--json", str(s3_json),
                       "--validate", "s3://arm/runs/valid",
                       "--storage-options", f"endpoint_url={endpoint}"])
    capsys.readouterr()
    assert rc == 0
    local, remote = json.loads(local_json.read_text()), json.loads(s3_json.read_text())
    assert remote["bags"] == ["s3://arm/runs/train"] and remote["validation"]["bags"] == ["s3://arm/runs/valid"]
    for key in ("samples", "messages", "base_parameters", "condition_number", "rmse", "friction", "bodies"):
        assert remote[key] == local[key], key
    assert {**remote["validation"], "bags": None} == {**local["validation"], "bags": None}
    assert (tmp_path / "s3.urdf").read_text() == (tmp_path / "local.urdf").read_text()
