"""The Rerun sink, headless: save an .rrd, read it back (entities, rows, values, stamps, statics,
blueprint), and every kind of bad input refused with a message naming it."""
from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from ledyn_ros.dynamics import link_transforms, load_model, split_torques
from ledyn_ros.viz import RerunSink, RerunSinkError, has_blueprint, parse_target, read_entities, read_scalars
from ledyn_ros.viz import rerun_sink

pytestmark = pytest.mark.timeout(120)   # a sink that hangs (spawn, connect) fails here

T0 = 1_765_000_000_123_456_789   # a realistic ROS stamp, ns since the epoch


@pytest.fixture(scope="module")
def puma():
    return load_model("puma560")


def sweep_states(model, N):
    v = np.linspace(0.5, 3.0, N)[:, None] * np.ones(model.n)
    return np.full((N, model.n), 0.4), v, v


def error_pct(s):
    return np.abs(s.coriolis / s.total) * 100.0


def test_live_samples_read_back_with_their_stamps_and_values(tmp_path, puma):
    q, qd, qdd = sweep_states(puma, 37)
    stamps = T0 + np.arange(37, dtype=np.int64) * 7_000_001     # uneven, 7 ms apart
    path = tmp_path / "live.rrd"
    sink = RerunSink(f"save:{path}", puma.joint_names, recording_name="live test")
    splits = [split_torques(puma, q[i], qd[i], qdd[i]) for i in range(37)]
    for t, s in zip(stamps, splits):
        sink.log_split(int(t), s, error_pct(s))
    sink.close()

    data = read_scalars(path)
    expected = {f"/torque/{j}/{p}" for j in puma.joint_names for p in rerun_sink.PARTS}
    expected |= {f"/error/{j}" for j in puma.joint_names}
    assert set(data) == expected
    for i, j in enumerate(puma.joint_names):
        for part in rerun_sink.PARTS:
            t, v = data[f"/torque/{j}/{part}"]
            np.testing.assert_array_equal(t, stamps)
            np.testing.assert_allclose(v, [getattr(s, part)[i] for s in splits], rtol=0, atol=1e-12)
        t, v = data[f"/error/{j}"]
        np.testing.assert_array_equal(t, stamps)
        np.testing.assert_allclose(v, [error_pct(s)[i] for s in splits], rtol=1e-12)
    # total is the sum of the parts, as logged
    j = puma.joint_names[1]
    tot = data[f"/torque/{j}/total"][1]
    parts = sum(data[f"/torque/{j}/{p}"][1] for p in ("inertial", "coriolis", "gravity"))
    np.testing.assert_allclose(tot, parts, atol=1e-9)


def test_styling_is_static_and_a_blueprint_is_stored(tmp_path, puma):
    path = tmp_path / "style.rrd"
    sink = RerunSink(f"save:{path}", puma.joint_names)
    s = split_torques(puma, *[np.full(6, 0.4)] * 3)
    sink.log_split(T0, s, error_pct(s))
    sink.close()
    ents = read_entities(path)
    for j in puma.joint_names:
        for part in rerun_sink.PARTS:
            e = ents[f"/torque/{j}/{part}"]
            assert e["static"] and "SeriesLines:colors" in e["components"]
            assert e["rows"] == 1 and "Scalars:scalars" in e["components"]
        assert "SeriesLines:names" in ents[f"/error/{j}"]["components"]
    assert has_blueprint(path)


def test_batch_is_sent_as_columns_and_reads_back(tmp_path, puma):
    N = 500
    q, qd, qdd = sweep_states(puma, N)
    s = split_torques(puma, q, qd, qdd)
    stamps = T0 + np.arange(N, dtype=np.int64) * 1_000_000
    path = tmp_path / "batch.rrd"
    sink = RerunSink(f"save:{path}", puma.joint_names, app_id="ledyn_offline")
    sink.log_batch(stamps, s, error_pct(s))
    sink.close()
    data = read_scalars(path)
    for i, j in enumerate(puma.joint_names):
        t, v = data[f"/torque/{j}/coriolis"]
        np.testing.assert_array_equal(t, stamps)
        np.testing.assert_allclose(v, s.coriolis[:, i], atol=1e-12)
        np.testing.assert_allclose(data[f"/error/{j}"][1], error_pct(s)[:, i], rtol=1e-12)
    # columns, not a row per log call: few chunks per entity for 500 rows
    from rerun.chunk import RrdReader
    chunks = [c for c in RrdReader(str(path)).stream() if c.entity_path == f"/torque/{puma.joint_names[0]}/total"
              and not c.is_static]
    assert 1 <= len(chunks) <= 3 and sum(c.num_rows for c in chunks) == N


def test_batch_without_errors_logs_no_error_rows(tmp_path, puma):
    q, qd, qdd = sweep_states(puma, 5)
    path = tmp_path / "noerr.rrd"
    with RerunSink(f"save:{path}", puma.joint_names) as sink:
        sink.log_batch(T0 + np.arange(5), split_torques(puma, q, qd, qdd))
    data = read_scalars(path)
    assert not any(k.startswith("/error/") for k in data)
    assert len(data[f"/torque/{puma.joint_names[0]}/gravity"][0]) == 5


def test_joint_state_and_pose_from_the_model(tmp_path, puma):
    path = tmp_path / "pose.rrd"
    sink = RerunSink(f"save:{path}", puma.joint_names, model=puma)
    rng = np.random.default_rng(3)
    qs = rng.uniform(-1, 1, (20, 6))
    stamps = T0 + np.arange(20, dtype=np.int64) * 100_000_000      # 10 Hz: every pose is logged
    for t, q in zip(stamps, qs):
        sink.log_joint_state(int(t), q, 2 * q, effort=3 * q)
    sink.close()
    data = read_scalars(path)
    np.testing.assert_allclose(data[f"/sim/{puma.joint_names[2]}/q"][1], qs[:, 2], atol=1e-12)
    np.testing.assert_allclose(data[f"/sim/{puma.joint_names[2]}/qd"][1], 2 * qs[:, 2], atol=1e-12)
    np.testing.assert_allclose(data[f"/sim/{puma.joint_names[5]}/effort"][1], 3 * qs[:, 5], atol=1e-12)

    import pyarrow as pa
    from rerun.chunk import RrdReader
    H = link_transforms(puma, qs)
    last = puma.links[-1].name
    rows = []
    for c in RrdReader(str(path)).stream():
        if c.entity_path == f"/arm/{last}" and not c.is_static:
            b = c.to_record_batch()
            t = b.column("stamp").cast(pa.int64()).to_numpy(zero_copy_only=False)
            tr = b.column("Transform3D:translation").to_pylist()
            rows += list(zip(t, tr))
    rows.sort()
    assert [t for t, _ in rows] == list(stamps)
    np.testing.assert_allclose(np.array([np.ravel(x) for _, x in rows]), H[:, -1, :3, 3], atol=1e-9)
    ents = read_entities(path)
    assert ents["/arm/skeleton"]["rows"] == 20


def test_pose_is_throttled_at_1khz(tmp_path, puma):
    path = tmp_path / "fast.rrd"
    sink = RerunSink(f"save:{path}", puma.joint_names, model=puma)
    for i in range(300):                                   # 0.3 s of 1 kHz states
        sink.log_joint_state(T0 + i * 1_000_000, np.full(6, 0.01 * i), np.zeros(6))
    sink.close()
    ents = read_entities(path)
    assert ents[f"/sim/{puma.joint_names[0]}/q"]["rows"] == 300
    assert 5 <= ents[f"/arm/{puma.links[0].name}"]["rows"] <= 12   # ~30 Hz


def test_infinite_error_becomes_a_gap(tmp_path):
    m = load_model("planar2")
    path = tmp_path / "gap.rrd"
    s = split_torques(m, [0.1, 0.2], [1.0, 1.0], [0.0, 0.0])
    with RerunSink(f"save:{path}", m.joint_names) as sink:
        sink.log_split(T0, s, [np.inf, 5.0])
        with pytest.raises(RerunSinkError, match="error_pct"):
            sink.log_split(T0 + 1, s, [np.nan, 5.0])
    v = read_scalars(path)[f"/error/{m.joint_names[0]}"][1]
    assert v.shape == (1,) and np.isnan(v[0])


@pytest.mark.parametrize("target, match", [
    ("", "target"), ("viewer", "target"), ("save:", "path"), ("save:out/x.txt", ".rrd"),
    ("connect:http://127.0.0.1:9876/proxy", "scheme"), ("connect:rerun+http://10.1.2.3:9876/proxy", "loopback"),
    ("connect:rerun+http://example.com/proxy", "loopback"), ("connect:rerun+http://127.0.0.1:99999/proxy", "port"),
])
def test_bad_targets(target, match):
    with pytest.raises(RerunSinkError, match=match):
        parse_target(target)


def test_target_forms():
    assert parse_target("spawn") == ("spawn", None)
    assert parse_target("connect") == ("connect", rerun_sink.DEFAULT_URL)
    assert parse_target("connect:rerun+http://[::1]:9000/proxy") == ("connect", "rerun+http://[::1]:9000/proxy")
    assert parse_target("save:a/b.rrd") == ("save", "a/b.rrd")


def test_remote_connect_needs_an_explicit_opt_in(monkeypatch):
    monkeypatch.setenv(rerun_sink.ALLOW_REMOTE_ENV, "1")
    assert parse_target("connect:rerun+http://10.1.2.3:9876/proxy")[0] == "connect"


def test_spawn_headless_fails_fast_and_clearly(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(RerunSinkError, match="display"):    # at once (a hang trips the timeout)
        RerunSink("spawn", ["a", "b"])


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_connect_without_a_viewer_is_refused_at_once():
    port = _free_port()
    with pytest.raises(RerunSinkError, match="no Rerun viewer"):
        RerunSink(f"connect:rerun+http://127.0.0.1:{port}/proxy", ["a"])


def test_connect_to_a_local_grpc_server_streams_and_closes():
    import rerun as rr
    port = _free_port()
    server = rr.RecordingStream("ledyn_test_server")
    server.serve_grpc(grpc_port=port)
    try:
        m = load_model("planar2")
        sink = RerunSink(f"connect:rerun+http://127.0.0.1:{port}/proxy", m.joint_names)
        s = split_torques(m, [0.1, 0.2], [1.0, 1.0], [1.0, 1.0])
        for i in range(10):
            sink.log_split(T0 + i * 10_000_000, s)
        sink.close()
        assert sink.close_error is None
    finally:
        server.disconnect()


def test_bad_arguments_and_data_are_refused_and_the_sink_keeps_working(tmp_path, puma):
    for names, fld in [([], "joint_names"), (["a", "a"], "joint_names"), ("abc", "joint_names"),
                       ([1, 2], "joint_names")]:
        with pytest.raises(RerunSinkError, match=fld):
            RerunSink(f"save:{tmp_path / 'x.rrd'}", names)
    with pytest.raises(RerunSinkError, match="model"):
        RerunSink(f"save:{tmp_path / 'x.rrd'}", ["a", "b"], model=puma)
    with pytest.raises(RerunSinkError, match="model"):
        RerunSink(f"save:{tmp_path / 'x.rrd'}", ["a", "b"], model="puma560")
    with pytest.raises(RerunSinkError, match="app_id"):
        RerunSink(f"save:{tmp_path / 'x.rrd'}", ["a"], app_id="")

    path = tmp_path / "bad.rrd"
    sink = RerunSink(f"save:{path}", puma.joint_names)
    good = split_torques(puma, *[np.full(6, 0.4)] * 3)

    class Partial:
        inertial = coriolis = gravity = np.zeros(6)

    class WithNaN:
        inertial = coriolis = gravity = np.zeros(6)
        total = np.array([np.nan, 0, 0, 0, 0, 0])

    bad_calls = [
        (lambda: sink.log_split(-1, good), "stamp_ns"),
        (lambda: sink.log_split(1.5, good), "stamp_ns"),
        (lambda: sink.log_split(True, good), "stamp_ns"),
        (lambda: sink.log_split(T0, Partial()), "total"),
        (lambda: sink.log_split(T0, WithNaN()), "NaN"),
        (lambda: sink.log_split(T0, good, np.ones(5)), "error_pct"),
        (lambda: sink.log_split(T0, good, "abc"), "error_pct"),
        (lambda: sink.log_joint_state(T0, np.ones(5), np.ones(6)), "q"),
        (lambda: sink.log_joint_state(T0, np.ones(6), [None] * 6), "qd"),
        (lambda: sink.log_joint_state(T0, np.ones(6), np.ones(6), prefix="torque"), "prefix"),
        (lambda: sink.log_batch([], good), "stamps_ns"),
        (lambda: sink.log_batch([0.5], good), "stamps_ns"),
        (lambda: sink.log_batch([T0, T0 + 1], good), "split_batch"),
    ]
    for call, match in bad_calls:
        with pytest.raises(RerunSinkError, match=match):
            call()
    sink.log_split(T0 + 5, good)        # the next good sample goes through
    sink.close()
    sink.close()                        # idempotent
    with pytest.raises(RerunSinkError, match="closed"):
        sink.log_split(T0 + 6, good)
    data = read_scalars(path)
    t, v = data[f"/torque/{puma.joint_names[0]}/total"]
    assert list(t) == [T0 + 5] and v[0] == pytest.approx(good.total[0], abs=1e-12)


def test_unwritable_save_path_is_a_clear_error(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    with pytest.raises(RerunSinkError, match="cannot write"):
        RerunSink(f"save:{blocker / 'sub' / 'x.rrd'}", ["a"])
    (tmp_path / "dir.rrd").mkdir()
    with pytest.raises(RerunSinkError, match="cannot write"):
        RerunSink(f"save:{tmp_path / 'dir.rrd'}", ["a"])


def test_joint_names_with_path_characters_are_escaped(tmp_path):
    m = load_model("planar2")
    path = tmp_path / "esc.rrd"
    with RerunSink(f"save:{path}", ["arm/shoulder", "elbow joint"]) as sink:
        sink.log_split(T0, split_torques(m, [0.1, 0.2], [1.0, 1.0], [1.0, 1.0]))
    keys = [k for k in read_scalars(path) if k.endswith("/total")]
    assert sorted(keys) == ["/torque/arm\\/shoulder/total", "/torque/elbow\\ joint/total"]


def test_telemetry_is_switched_off_before_rerun_loads():
    env = dict(os.environ, FORCE_RERUN_ANALYTICS="1", TELEMETRY_ENABLED="true",
               RERUN_TELEMETRY_ENDPOINT="http://203.0.113.1:4317")
    code = ("import os, sys\n"
            "from ledyn_ros.viz import rerun_sink\n"
            "assert 'rerun' in sys.modules\n"
            "print(os.environ.get('FORCE_RERUN_ANALYTICS'), os.environ['TELEMETRY_ENABLED'], os.environ['CI'],"
            " os.environ.get('RERUN_TELEMETRY_ENDPOINT'))\n")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["None", "false", "1", "None"]


def test_rerun_is_imported_only_by_the_viz_package():
    import pathlib
    root = pathlib.Path(rerun_sink.__file__).resolve().parents[1]
    offenders = [p for p in root.rglob("*.py") if "viz" not in p.parts
                 and any(ln.strip().startswith(("import rerun", "from rerun")) for ln in p.read_text().splitlines())]
    assert offenders == []


def test_installed_rerun_is_the_pinned_version():
    from importlib.metadata import version
    assert version("rerun-sdk") == rerun_sink.RERUN_VERSION


def _quat_matrix(x, y, z, w):
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


@pytest.mark.parametrize("arm", ["stanford", "puma560"])
def test_logged_pose_is_the_pose_of_the_urdf_export_in_rerun(tmp_path, arm):
    """The sink logs H_l from link_transforms; Rerun's own URDF kinematics of the export
    (rerun.urdf.UrdfTree) puts the hand frame at the same place (to Rerun's float32)."""
    import rerun as rr
    from ledyn_ros.dynamics.urdf_export import hand_frame_name, to_urdf
    model = load_model(arm)
    path = tmp_path / f"{arm}.urdf"
    path.write_text(to_urdf(model))
    tree = rr.urdf.UrdfTree.from_file_path(path)
    rng = np.random.default_rng(7)
    for q in rng.uniform(-0.8, 0.8, (5, model.n)):
        values = dict(zip(model.joint_names, q))
        T = {tree.root_link().name: np.eye(4)}
        for joint in tree.joints():                 # parents come first in the export
            t = joint.compute_transform(values.get(joint.name, 0.0), clamp=False)
            A = np.eye(4)
            A[:3, :3] = _quat_matrix(*np.ravel(t.quaternion.as_arrow_array().to_pylist()[0]))
            A[:3, 3] = np.ravel(t.translation.as_arrow_array().to_pylist()[0])
            T[joint.child_link] = T[joint.parent_link] @ A
        H = link_transforms(model, q)
        np.testing.assert_allclose(T[hand_frame_name(model)], H[-1], atol=2e-6)


def test_a_failing_background_send_is_reported_to_the_caller(tmp_path):
    m = load_model("planar2")
    sink = RerunSink(f"save:{tmp_path / 'fail.rrd'}", m.joint_names)
    s = split_torques(m, [0.1, 0.2], [1.0, 1.0], [1.0, 1.0])

    def broken(*a, **k):
        raise RuntimeError("disk on fire")

    sink.rec.send_columns = broken
    sink.log_split(T0, s)
    sink._wake.set()
    deadline = time.monotonic() + 30
    while sink.error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert "disk on fire" in (sink.error or "")
    with pytest.raises(RerunSinkError, match="streaming failed.*disk on fire"):
        sink.log_split(T0 + 1, s)
    sink.close()                      # never raises


def test_samples_are_sent_in_the_background_while_logging(tmp_path):
    """Live plots: data reaches the file before close() (within a few sender periods)."""
    m = load_model("planar2")
    path = tmp_path / "bg.rrd"
    sink = RerunSink(f"save:{path}", m.joint_names)
    s = split_torques(m, [0.1, 0.2], [1.0, 1.0], [1.0, 1.0])
    sink.log_split(T0, s)
    deadline = time.monotonic() + 30
    while sink._split_buf.stamps and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not sink._split_buf.stamps        # taken and sent by the sender thread
    assert sink._thread.is_alive()
    sink.close()
    assert not sink._thread.is_alive()
    assert len(read_scalars(path)[f"/torque/{m.joint_names[0]}/total"][0]) == 1


def test_blueprint_lays_out_one_plot_per_joint(tmp_path, puma):
    from ledyn_ros.viz import blueprint_views
    path = tmp_path / "bp.rrd"
    with RerunSink(f"save:{path}", puma.joint_names, model=puma) as sink:
        sink.log_split(T0, split_torques(puma, *[np.full(6, 0.4)] * 3))
        sink.log_joint_state(T0, np.full(6, 0.4), np.zeros(6), prefix="state")
    views = blueprint_views(path)
    for j in puma.joint_names:
        assert ("TimeSeries", f"torque/{j}", f"{j} force parts") in views
        assert ("TimeSeries", f"state/{j}", f"state {j}") in views
    assert any(c == "TimeSeries" and o == "error" for c, o, _ in views)
    assert any(c == "3D" and o == "arm" for c, o, _ in views)


def test_a_joint_state_only_sink_gets_no_torque_tabs_once_it_logs(tmp_path):
    from ledyn_ros.viz import blueprint_views
    m = load_model("planar2")
    path = tmp_path / "sim.rrd"
    with RerunSink(f"save:{path}", m.joint_names) as sink:
        sink.log_joint_state(T0, [0.1, 0.2], [0.0, 0.0])
    reader_views = blueprint_views(path)           # every blueprint sent, the last active
    assert ("TimeSeries", f"sim/{m.joint_names[0]}", f"sim {m.joint_names[0]}") in reader_views
    assert sink._blueprint_split is False


@pytest.mark.parametrize("env, match", [
    ({}, "headless"),
    ({"DISPLAY": ":97"}, "no X server socket"),
    ({"WAYLAND_DISPLAY": "wayland-97", "XDG_RUNTIME_DIR": "/nonexistent"}, "does not exist"),
])
def test_display_problems_are_named(env, match):
    assert match in rerun_sink.display_problem(env)


def test_a_viewer_that_does_not_come_up_is_an_error_not_a_hang(tmp_path, monkeypatch):
    fake = tmp_path / "rerun"
    fake.write_text("#!/bin/sh\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setattr(rerun_sink, "display_problem", lambda environ=None: None)
    monkeypatch.setattr(rerun_sink, "_viewer_executable", lambda: str(fake))
    monkeypatch.setattr(rerun_sink, "SPAWN_PORT", _free_port())
    with pytest.raises(RerunSinkError, match="does not listen"):
        RerunSink("spawn", ["a"])
