"""The live identification loop's glue (doc/identify.md, "The loop, live"): the comparison of two
runs' node bags (``ledyn_ros/experiments/loop_compare.py``) on bags written here with known errors,
and ``ledyn_live --command-terms``. The loop itself runs as written in test_doc_commands.py."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from ledyn_ros.dynamics import inverse_dynamics, load_model
from ledyn_ros.dynamics.urdf_export import to_urdf
from ledyn_ros.experiments import live, loop_compare

RATE_REF, RATE_JS, SECONDS = 100, 400, 3.0
T0_NS = 1_800_000_000 * 10**9


@pytest.fixture(scope="module")
def truth(tmp_path_factory):
    """The PUMA 560 with viscous and Coulomb friction, as a URDF file (what --truth takes)."""
    m = load_model("puma560")
    joints = tuple(dataclasses.replace(j, damping=0.5 + 0.2 * k, friction=1.0 + 0.3 * k) for k, j in enumerate(m.joints))
    path = tmp_path_factory.mktemp("truth") / "truth.urdf"
    path.write_text(to_urdf(dataclasses.replace(m, joints=joints)))
    return path, load_model(str(path))


def motion(t, n):
    k = np.arange(n)
    w = 2 * np.pi * (0.3 + 0.1 * k)
    a = 0.4 + 0.05 * k
    return a * np.sin(w * t[:, None]), a * w * np.cos(w * t[:, None]), -a * w * w * np.sin(w * t[:, None])


def needed(model, q, qd, qdd):
    """The torque to follow (q, q̇, q̈) on ``model``: eq. 2 plus f_v q̇ + f_c sign(q̇), written out."""
    fv = np.array([j.damping for j in model.joints])
    fc = np.array([j.friction for j in model.joints])
    return inverse_dynamics(model, q, qd, qdd) + fv * qd + fc * np.sign(qd)


def write_run(path, model, bias, offset, pd, skip_every=0, with_commands=True, no_effort_every=0):
    """A bag as the node records one under ledyn_live: references at RATE_REF (joints reversed), each
    answered with ~/total (its stamp) and ~/effort_command = needed torque + ``bias``; the sim's
    joint_states at RATE_JS (joints in another order, one extra): q = q_ref + ``offset``, effort =
    needed torque + bias + ``pd``. ``skip_every``: every so many references go unanswered;
    ``no_effort_every``: every so many joint states have no effort."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    store = get_typestore(Stores.ROS2_JAZZY)
    T = store.types
    n, names = model.n, list(model.joint_names)
    Time, Header, Duration = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Duration"]

    def header(ns):
        return Header(stamp=Time(sec=int(ns // 10**9), nanosec=int(ns % 10**9)), frame_id="")

    def joint_state(ns, nm, pos, eff):
        return T["sensor_msgs/msg/JointState"](header=header(ns), name=nm, position=np.asarray(pos, float),
                                               velocity=np.zeros(len(nm)), effort=np.asarray(eff, float))

    t_js = np.arange(int(SECONDS * RATE_JS)) / RATE_JS
    q, qd, qdd = motion(t_js, n)
    tau = needed(model, q, qd, qdd) + bias
    rev = names[::-1]
    with Writer(path, version=8, storage_plugin=StoragePlugin.MCAP) as w:
        c_ref = w.add_connection("/reference", "trajectory_msgs/msg/JointTrajectory", typestore=store)
        c_tot = w.add_connection("/inverse_dynamics/total", "sensor_msgs/msg/JointState", typestore=store)
        c_cmd = w.add_connection("/inverse_dynamics/effort_command", "std_msgs/msg/Float64MultiArray", typestore=store)
        c_js = w.add_connection("/joint_states", "sensor_msgs/msg/JointState", typestore=store)
        step = RATE_JS // RATE_REF
        for i, t in enumerate(t_js):
            ns = T0_NS + int(round(t * 1e9))
            if i % step == 0:
                r = i // step
                point = T["trajectory_msgs/msg/JointTrajectoryPoint"](
                    positions=q[i][::-1].copy(), velocities=qd[i][::-1].copy(), accelerations=qdd[i][::-1].copy(),
                    effort=np.zeros(0), time_from_start=Duration(sec=0, nanosec=0))
                msg = T["trajectory_msgs/msg/JointTrajectory"](header=header(ns), joint_names=rev, points=[point])
                w.write(c_ref, ns, store.serialize_cdr(msg, "trajectory_msgs/msg/JointTrajectory"))
                if with_commands and not (skip_every and r % skip_every == 1):
                    w.write(c_tot, ns, store.serialize_cdr(joint_state(ns, names, q[i], tau[i]),
                                                           "sensor_msgs/msg/JointState"))
                    cmd = T["std_msgs/msg/Float64MultiArray"](
                        layout=T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0), data=tau[i].copy())
                    w.write(c_cmd, ns, store.serialize_cdr(cmd, "std_msgs/msg/Float64MultiArray"))
            order = [2, 0, 1] + list(range(3, n))
            nm = [names[k] for k in order] + ["extra_joint"]
            pos = [(q[i] + offset)[k] for k in order] + [0.0]
            eff = [(tau[i] + pd)[k] for k in order] + [0.0]
            if no_effort_every and i % no_effort_every == 3:
                eff = []
            w.write(c_js, ns, store.serialize_cdr(joint_state(ns, nm, pos, eff), "sensor_msgs/msg/JointState"))
    return path


def test_known_errors_come_out_exactly(truth, tmp_path):
    path, model = truth
    n = model.n
    bias = np.linspace(0.1, 0.6, n) * np.array([1, -1] * (n // 2))
    offset = np.linspace(1e-3, 6e-3, n)
    pd = -np.linspace(0.2, 0.7, n)
    run = loop_compare.read_run(write_run(tmp_path / "a", model, bias, offset, pd, skip_every=7, no_effort_every=10),
                                model.joint_names)
    assert run.skipped == {"joint_states_without_effort": int(SECONDS * RATE_JS) // 10}     # counted, left out
    m = loop_compare.metrics(run, model, skip=1.0)
    # references after 1 s, one in 7 unanswered
    answered = [r for r in range(int(SECONDS * RATE_REF)) if r % 7 != 1 and r >= RATE_REF]
    assert m["references"] == len(answered)
    for k, j in enumerate(model.joint_names):
        assert m["feedforward_error_rms"][j] == pytest.approx(abs(bias[k]), rel=1e-9, abs=1e-12)
        assert m["tracking_error_rms"][j] == pytest.approx(offset[k], rel=1e-9)
        assert m["tracking_error_max"][j] == pytest.approx(offset[k], rel=1e-9)
        assert m["feedback_effort_rms"][j] == pytest.approx(abs(pd[k]), rel=1e-9)
    assert m["all_joints"]["feedforward_error_rms"] == pytest.approx(np.sqrt(np.mean(bias ** 2)), rel=1e-9)


def test_the_needed_torque_is_the_truths_with_its_friction(truth):
    _, model = truth
    t = np.linspace(0.0, 2.0, 50)
    q, qd, qdd = motion(t, model.n)
    got = loop_compare.needed_torque(model, q, qd, qdd)
    assert np.max(np.abs(got - needed(model, q, qd, qdd))) < 1e-12
    bare = load_model("puma560")           # the same arm without friction differs by the friction
    diff = got - loop_compare.needed_torque(bare, q, qd, qdd)
    assert np.max(np.abs(diff - (np.array([0.5 + 0.2 * k for k in range(6)]) * qd
                                 + np.array([1.0 + 0.3 * k for k in range(6)]) * np.sign(qd)))) < 1e-12


def test_the_command_gives_the_ratio_and_json(truth, tmp_path, capsys):
    path, model = truth
    n = model.n
    small = np.full(n, 0.05)
    write_run(tmp_path / "runs" / "nominal" / "inverse_dynamics_20260101_000000_000000", model, 10 * small,
              np.full(n, 4e-3), np.full(n, 0.5), skip_every=0)
    write_run(tmp_path / "runs" / "identified", model, small, np.full(n, 1e-3), np.full(n, 0.1))
    out = tmp_path / "cmp.json"
    rc = loop_compare.main(["--truth", str(path), f"nominal={tmp_path / 'runs' / 'nominal'}",
                            f"identified={tmp_path / 'runs' / 'identified'}", "--json", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    res = json.loads(out.read_text())
    ratio = res["ratios"]["nominal/identified"]
    assert ratio["feedforward_error_rms"] == pytest.approx(10.0, rel=1e-9)
    assert ratio["tracking_error_rms"] == pytest.approx(4.0, rel=1e-9)
    assert ratio["feedback_effort_rms"] == pytest.approx(5.0, rel=1e-9)
    assert "nominal/identified: feed-forward error 10x" in text


def test_the_newest_bag_of_a_folder(tmp_path):
    for name in ("inverse_dynamics_20260101_000000_000000", "inverse_dynamics_20260102_000000_000000"):
        (tmp_path / name).mkdir()
        (tmp_path / name / "metadata.yaml").write_text("x")
    (tmp_path / "notes").mkdir()
    assert loop_compare.newest_bag(tmp_path).name == "inverse_dynamics_20260102_000000_000000"
    assert loop_compare.newest_bag(tmp_path / "inverse_dynamics_20260101_000000_000000").name.endswith("01_000000_000000")


@pytest.mark.parametrize("case, words", [
    ("no_commands", "no ~/effort_command messages"),
    ("other_joints", "lacks the joints"),
    ("missing", "no such bag or folder"),
    ("empty_folder", "no bag in this folder"),
])
def test_bad_runs_are_refused_with_their_reason(truth, tmp_path, capsys, case, words):
    path, model = truth
    n = model.n
    truth_arg = str(path)
    bag = tmp_path / "run"
    if case == "no_commands":
        write_run(bag, model, np.zeros(n), np.zeros(n), np.zeros(n), with_commands=False)
    elif case == "other_joints":
        write_run(bag, model, np.zeros(n), np.zeros(n), np.zeros(n))
        other = tmp_path / "renamed.urdf"           # the same arm, its joints named otherwise
        renamed = tuple(dataclasses.replace(j, name=f"axis_{k}") for k, j in enumerate(model.joints))
        other.write_text(to_urdf(dataclasses.replace(model, joints=renamed)))
        truth_arg = str(other)
    elif case == "empty_folder":
        bag.mkdir()
    rc = loop_compare.main(["--truth", truth_arg, f"a={bag}", f"b={bag}"])
    err = capsys.readouterr().err
    assert rc == 2
    assert words in err and "Traceback" not in err


def test_bad_arguments_exit_2(truth, tmp_path):
    path, _ = truth
    for argv in (["--truth", str(path), "nominal"], ["--truth", str(path), "a=x", "a=y"],
                 ["--truth", str(path), "a=x", "--skip", "-1"]):
        with pytest.raises(SystemExit) as e:
            loop_compare.main(argv)
        assert e.value.code == 2


def test_ledyn_live_command_terms_reach_the_node():
    args = live.parse_args(["--model", "puma560", "--command-terms", "inertial", "coriolis", "gravity", "friction"])
    procs = live.plan(args.model, command_terms=args.command_terms)
    node = next(p for p in procs if p.executable == live.NODE)
    assert node.parameters["command_terms"] == "[inertial, coriolis, gravity, friction]"
    assert "command_terms:=[inertial, coriolis, gravity, friction]" in " ".join(node.ros_args())
    assert "command_terms" not in next(p for p in live.plan("puma560") if p.executable == live.NODE).parameters
    for bad in (["--command-terms", "gravity", "gravity"], ["--command-terms", "torque"], ["--command-terms"]):
        with pytest.raises(SystemExit) as e:
            live.parse_args(bad)
        assert e.value.code == 2
