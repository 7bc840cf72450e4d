"""Tables from bags any recorder left (``ros2 bag record /joint_states`` on a robot): written here
with rosbags, in rosbag2 MCAP, rosbag2 SQLite3 and ROS 1 storage; the split computed from the
recorded states with a non-causal q̈, the measured effort against it, bad messages counted."""
from __future__ import annotations

import numpy as np
import pytest

import robot_bags as rb
from ledyn_ros.analysis import acceleration, cli
from ledyn_ros.analysis.states import StatesAnalysis
from ledyn_ros.bags.sources import RosbagsStream, open_bag
from ledyn_ros.dynamics import coriolis_error_pct, load_model, split_torques

MODEL = load_model("puma560")
NAMES = MODEL.joint_names
OFFSET = np.array([0.5, -1.0, 0.25, 0.0, 0.02, -0.03])      # a model error the effort table must show


def bag_path(tmp_path, storage, stem="robot"):
    return tmp_path / (f"{stem}_{storage}.bag" if storage == "ros1" else f"{stem}_{storage}")


def analyse(bag, **kw):
    states = StatesAnalysis(MODEL, kw.pop("payload_model", "rigid_body"), **kw)
    stream, run = cli.analyse_bag(bag, progress=False, states=states)
    return stream, run, states


@pytest.fixture(scope="module")
def trajectory():
    t, q, qd, qdd = rb.sinusoid(6, 3000)
    return t, q, qd, qdd, split_torques(MODEL, q, qd, qdd)


@pytest.mark.parametrize("storage", rb.STORAGES)
def test_the_split_and_the_measured_effort_from_a_joint_states_bag(tmp_path, trajectory, storage):
    t, q, qd, qdd, s = trajectory
    perm = [3, 0, 5, 1, 4, 2]                        # a robot's joint order, not the model's
    names = [NAMES[k] for k in perm] + ["gripper_finger"]
    extra = np.zeros((len(t), 1))
    bag = rb.write_bag(bag_path(tmp_path, storage), storage, rb.joint_states_messages(
        storage, names, t, np.hstack([q[:, perm], extra]), np.hstack([qd[:, perm], extra]),
        np.hstack([(s.total + OFFSET)[:, perm], extra])))
    stream, run, states = analyse(bag)
    assert isinstance(stream, RosbagsStream) == (storage != "mcap")
    assert stream.report.complete and stream.report.messages == len(t)
    assert run.samples == 0                          # no recorded split ...
    assert states.samples == len(t) - 2 and states.edge == 2 and not states.rejected   # ... computed
    # the error table equals the one from the exact q̈ to within the q̈ estimate's effect
    exact = StatesAnalysis(MODEL)
    exact.binned.add(np.zeros(len(t) - 2), np.abs(qd[1:-1]).max(axis=1),
                     coriolis_error_pct(split_torques(MODEL, q[1:-1], qd[1:-1], qdd[1:-1])))
    got, want = states.binned.rows(), exact.binned.rows()
    assert [r["count"] for r in got] == [r["count"] for r in want]
    for a, b in zip(got, want):
        for j in range(1, 7):
            assert a[f"median{j}"] == pytest.approx(b[f"median{j}"], rel=0.02)
            assert a[f"p95_{j}"] == pytest.approx(b[f"p95_{j}"], rel=0.02)
    # measured minus computed: the offset, per joint, in every bin and over the run
    overall = states.effort.rows()[-1]
    assert overall["speed_lo"] is None
    for j in range(6):
        assert overall[f"count{j + 1}"] == len(t) - 2
        assert overall[f"mean{j + 1}"] == pytest.approx(OFFSET[j], abs=2e-3)
        assert overall[f"rms{j + 1}"] == pytest.approx(abs(OFFSET[j]), abs=2e-3)


def test_every_storage_gives_the_same_tables(tmp_path, trajectory):
    t, q, qd, _, s = trajectory
    out = {}
    for storage in rb.STORAGES:
        bag = rb.write_bag(bag_path(tmp_path, storage), storage,
                           rb.joint_states_messages(storage, NAMES, t, q, qd, s.total))
        _, _, st = analyse(bag)
        out[storage] = (st.binned.rows(), st.effort.rows())
    assert out["mcap"] == out["sqlite3"] == out["ros1"]


def test_a_single_db3_file_and_a_bag_without_efforts(tmp_path, trajectory):
    t, q, qd, _, _ = trajectory
    folder = rb.write_bag(tmp_path / "plain", "sqlite3", rb.joint_states_messages("sqlite3", NAMES, t, q, qd))
    db3 = next(folder.glob("*.db3"))
    stream, _, states = analyse(db3)
    assert isinstance(stream, RosbagsStream) and states.samples == len(t) - 2
    assert states.effort.samples == 0 and states.effort.rows() == []


def test_velocities_not_recorded_come_from_the_positions(tmp_path, trajectory):
    t, q, qd, qdd, _ = trajectory
    bag = rb.write_bag(tmp_path / "positions", "mcap", rb.joint_states_messages("mcap", NAMES, t, q))
    _, _, states = analyse(bag)
    assert states.samples == len(t) - 2 and states.velocity_estimated
    assert "q̇ and q̈ from q" in states.summary()
    v, a = acceleration.estimate(t, q, None, "central")
    assert np.abs(v - qd[1:-1]).max() < 1e-4 and np.abs(a - qdd[1:-1]).max() < 5e-2


def test_out_of_order_repeated_and_bad_messages_are_counted_and_gaps_restart(tmp_path, trajectory):
    t, q, qd, _, _ = trajectory
    t = t[:400].copy()
    t[200:] += 2_000_000_000                         # a 2 s gap: the estimate restarts after it
    msgs = list(rb.joint_states_messages("mcap", NAMES, t, q[:400], qd[:400]))
    store = rb.ROS2
    bad = [
        ("/joint_states", "sensor_msgs/msg/JointState", rb.joint_state(store, t[50], NAMES, q[50], qd[50]), 0),
        ("/joint_states", "sensor_msgs/msg/JointState", rb.joint_state(store, t[10], NAMES, q[10], qd[10]), 0),
        ("/joint_states", "sensor_msgs/msg/JointState",
         rb.joint_state(store, t[51] + 1, NAMES, np.full(6, np.nan), qd[51]), 0),
        ("/joint_states", "sensor_msgs/msg/JointState",
         rb.joint_state(store, t[51] + 2, [], [], []), 0),      # no names (5 of 6 are a part now)
        ("/joint_states", "sensor_msgs/msg/JointState",
         rb.joint_state(store, t[51] + 3, NAMES, q[51][:4], qd[51]), 0),
        ("/gripper/joint_states", "sensor_msgs/msg/JointState",
         rb.joint_state(store, t[52], ["finger"], [0.01], [0.0]), 0),
    ]
    msgs = msgs[:51] + bad + msgs[51:]               # after sample 50: a repeat, a late one, damage
    bag = rb.write_bag(tmp_path / "messy", "mcap", [(a, b, c, 1 + i) for i, (a, b, c, _) in enumerate(msgs)])
    _, _, states = analyse(bag, max_gap=0.5)
    # the node's reasons (pipeline.joints): a gripper's own list names joints the model lacks
    assert dict(states.rejected) == {"stamp_repeated": 1, "stamp_backwards": 1, "non_finite": 1,
                                     "missing_joint": 1, "unknown_joint": 1, "length_mismatch": 1}
    assert states.gaps == 1 and states.edge == 4 and states.samples == 400 - 4


def test_memory_stays_bounded_with_ever_new_joint_name_lists():
    states = StatesAnalysis(MODEL)
    for k in range(500):
        names = [f"{n}_{k}" for n in NAMES[:2]] + list(NAMES)    # extra joints, new each time
        states.feed_state("/joint_states", rb.joint_state(rb.ROS2, 10**9 + k * 10**6, names,
                                                          np.zeros(8), np.zeros(8)))
    states.finish()
    assert len(states._matcher._cache) <= 32 and states.accepted == 500 and states.samples == 498


def test_the_payload_from_the_command_line_or_the_recorded_topic(tmp_path, trajectory):
    t, q, qd, qdd, _ = trajectory
    frame = MODEL.links[-1].name
    msgs = list(rb.joint_states_messages("mcap", NAMES, t, q, qd))
    msgs.insert(1500, ("/payload", "geometry_msgs/msg/InertiaStamped",
                       rb.inertia_stamped(rb.ROS2, t[1500], 2.0, frame), int(t[1500])))
    bag = rb.write_bag(tmp_path / "loaded", "mcap", msgs)
    _, _, recorded = analyse(bag, payload_model="paper")
    assert recorded.payloads_seen == [2.0] and recorded.binned.loads() == [0.0, 2.0]
    _, _, given = analyse(bag, payload_model="paper", payload=cli.parse_payload("1.5"))
    assert given.binned.loads() == [1.5]


def test_non_causal_acceleration_beats_the_nodes_on_a_known_trajectory():
    """The estimates against the exact q̈ of a sinusoid at 1 kHz with 50 µs stamp jitter, without
    and with velocity noise (σ = 1e-3 rad/s): the central difference is second order where the
    node's backward difference is first; Savitzky-Golay trades a small bias for much less noise."""
    rng = np.random.default_rng(7)
    N, w = 4000, 2 * np.pi * 0.7
    t = (np.arange(N) * 1_000_000 + rng.integers(-50_000, 50_000, N)).astype(np.int64)
    ts = t * 1e-9
    q, qd, qdd = (f(w * ts)[:, None] for f in (np.sin, lambda x: w * np.cos(x), lambda x: -w * w * np.sin(x)))

    def rms(method, window=None, noise=0.0):
        vel = qd + noise * np.random.default_rng(3).standard_normal(qd.shape)
        _, a = acceleration.estimate(t, q, vel, method, window)
        b, f = acceleration.lookbehind(method, window), acceleration.lookahead(method, window)
        return float(np.sqrt(np.mean((a - qdd[b:N - f]) ** 2)))
    backward, central, savgol = rms("backward"), rms("central"), rms("savgol", 11)
    assert central < backward / 100 and savgol < backward / 10
    noisy = {m: rms(m, win, 1e-3) for m, win in (("backward", None), ("central", None), ("savgol", 11))}
    assert noisy["savgol"] < noisy["central"] / 4 < noisy["backward"] / 4


def test_the_command_line_on_a_robot_bag(tmp_path, trajectory, capsys):
    t, q, qd, _, s = trajectory
    bag = rb.write_bag(tmp_path / "cli", "sqlite3", rb.joint_states_messages("sqlite3", NAMES, t, q, qd, s.total))
    out = tmp_path / "out"
    rc = cli.main(["--model", "puma560", str(bag), "--out", str(out), "--no-figures", "--no-progress",
                   "--qdd-method", "savgol", "--qdd-window", "7"])
    text = capsys.readouterr().out
    assert rc == 0
    assert "computed with puma560 from the recorded joint states" in text
    assert "q̈ savgol (window 7)" in text and "Measured effort minus the computed total" in text
    assert (out / "binned_states_cli.csv").is_file() and (out / "effort_cli.csv").is_file()
    assert cli.main([str(bag), "--no-progress"]) == 0
    assert "--model M computes them from its joint states" in capsys.readouterr().out


@pytest.mark.parametrize("argv, message", [
    (["--root", "base_link"], "need --model"),
    (["--model", "puma560", "--root", "base_link"], "URDF"),
    (["--model", "puma560", "--qdd-method", "savgol", "--qdd-window", "4"], "odd"),
    (["--model", "puma560", "--payload", "1,2"], "KG"),
    (["--model", "puma560", "--max-gap", "0"], "max-gap"),
])
def test_bad_arguments_are_named(tmp_path, argv, message, capsys):
    with pytest.raises(SystemExit) as ei:
        cli.main([str(tmp_path), *argv])
    assert ei.value.code == 2 and message in capsys.readouterr().err


def test_a_damaged_sqlite_bag_is_an_error_not_a_crash(tmp_path, trajectory, capsys):
    t, q, qd, _, _ = trajectory
    folder = rb.write_bag(tmp_path / "cut", "sqlite3", rb.joint_states_messages("sqlite3", NAMES, t, q, qd))
    db3 = next(folder.glob("*.db3"))
    data = db3.read_bytes()
    db3.write_bytes(data[:len(data) // 3])
    rc = cli.main(["--model", "puma560", str(folder), "--no-progress"])
    assert rc in (0, 1)
    err = capsys.readouterr().err
    assert "cut" in err and "Traceback" not in err


def test_open_bag_names_what_is_not_a_bag(tmp_path):
    from ledyn_ros.bags.reader import BagError
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError, match="without an .mcap or .db3 file"):
        open_bag(tmp_path / "empty")
    junk = tmp_path / "junk.db3"
    junk.write_bytes(b"SQLite format 3\x00" + b"\x00" * 100)
    with pytest.raises(BagError, match="not a readable sqlite3 bag"):
        open_bag(junk)


def test_joint_states_in_parts_give_the_tables_of_whole_messages(tmp_path, trajectory):
    """A robot whose arm driver and wrist controller publish apart (issue 28): joints 1-3 with
    velocities and 4-6 positions only, two messages under one stamp, written with rosbags. The
    node's assembler makes one positions-only state of each pair: the same tables, bit for bit, as
    whole positions-only messages; a part with no partner is given up (stale_joint, counted)."""
    t, q, qd, qdd, _ = trajectory
    whole = rb.write_bag(tmp_path / "whole", "mcap", rb.joint_states_messages("mcap", NAMES, t, q))

    def parts():
        for i in range(len(t)):
            if i == 1000:      # the wrist's message lost: the arm's part is given up by the next
                yield ("/joint_states", "sensor_msgs/msg/JointState",
                       rb.joint_state(rb.ROS2, t[i], NAMES[:3], q[i, :3], qd[i, :3]), int(t[i]))
                continue
            # the parts in either order, the extra gripper joint ignored
            a = ("/joint_states", "sensor_msgs/msg/JointState",
                 rb.joint_state(rb.ROS2, t[i], NAMES[:3], q[i, :3], qd[i, :3]), int(t[i]))
            b = ("/joint_states", "sensor_msgs/msg/JointState",
                 rb.joint_state(rb.ROS2, t[i], list(NAMES[3:]) + ["gripper"], list(q[i, 3:]) + [0.01]),
                 int(t[i]) + 1000)
            yield from ((b, a) if i % 2 else (a, b))
    split = rb.write_bag(tmp_path / "parts", "mcap", parts())
    skew = 0.0005                      # half the period: a lost part cannot be made up by the next
    _, run_w, sw = analyse(whole, max_skew=skew)
    _, run_p, sp = analyse(split, max_skew=skew)
    assert sp.rejected == {"stale_joint": 1} and sw.rejected == {}
    assert sp.velocity_estimated and sp.accepted == sw.accepted - 1
    # without message 1000 in the whole bag too: the same states, the same tables
    drop = rb.write_bag(tmp_path / "whole_drop", "mcap",
                        (m for i, m in enumerate(rb.joint_states_messages("mcap", NAMES, t, q)) if i != 1000))
    _, _, sd = analyse(drop, max_skew=skew)
    assert sp.samples == sd.samples and sp.gaps == sd.gaps
    assert sp.result().binned.rows() == sd.result().binned.rows()
    assert sp.summary() == sd.summary() + "; left out: stale_joint 1"
