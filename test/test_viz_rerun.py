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
from ledyn_ros.viz import RerunSink, RerunSinkError, parse_target
from ledyn_ros.viz import rerun_sink
from rerun_support import SavingViewer, has_blueprint, read_entities, read_scalars, real_viewer, wait_rows

pytestmark = pytest.mark.timeout(120)   # a sink that hangs (spawn, connect) fails here

T0 = 1_765_000_000_123_456_789   # a realistic ROS stamp, ns since the epoch


@pytest.fixture(scope="module")
def puma():
    return load_model("puma560")


def static_values(path, column):
    """{entity path: last static value of ``column``} in an .rrd's recording."""
    from rerun.chunk import RrdReader
    out = {}
    for c in RrdReader(str(path)).stream():
        b = c.to_record_batch()
        if c.is_static and column in b.schema.names:
            out[c.entity_path] = b.column(column).to_pylist()[-1]
    return out


def rgba(value):
    """(r, g, b, a) of a Rerun colour as stored (one packed 0xRRGGBBAA, in a list)."""
    v = value[0] if isinstance(value, list) else value
    return ((v >> 24) & 255, (v >> 16) & 255, (v >> 8) & 255, v & 255)


def view_properties(path):
    """{view name: {component: last value}} of every view in an .rrd's blueprints, with the
    properties stored under the view (axis range, visible time ranges, contents)."""
    from rerun.chunk import RrdReader
    reader = RrdReader(str(path))
    by_id: dict[str, dict] = {}
    for store in reader.blueprints():
        for c in reader.stream(store=store):
            if not c.entity_path.startswith("/view/"):
                continue
            view = c.entity_path.split("/")[2]
            b = c.to_record_batch()
            for col in b.schema.names:
                if ":" not in col:           # the index columns
                    continue
                vals = [x for x in b.column(col).to_pylist() if x is not None]
                if vals:
                    by_id.setdefault(view, {})[col] = vals[-1]
    return {v["ViewBlueprint:display_name"][0]: v for v in by_id.values() if "ViewBlueprint:display_name" in v}


def blueprint_contents(path):
    return {name: v.get("ViewContents:query") for name, v in view_properties(path).items()}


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
    expected |= {f"/error/{j}" for j in puma.joint_names} | {f"/error_rms/{j}" for j in puma.joint_names}
    assert set(data) == expected | {"/tolerance"}
    t_tol, v_tol = data["/tolerance"]            # the 5 % line spans what was logged
    assert t_tol.min() == stamps[0] and t_tol.max() == stamps[-1] and np.all(v_tol == 5.0)
    for i, j in enumerate(puma.joint_names):
        for part in rerun_sink.PARTS:
            t, v = data[f"/torque/{j}/{part}"]
            np.testing.assert_array_equal(t, stamps)
            np.testing.assert_allclose(v, [getattr(s, part)[i] for s in splits], rtol=0, atol=1e-12)
        t, v = data[f"/error/{j}"]
        np.testing.assert_array_equal(t, stamps)
        np.testing.assert_allclose(v, [error_pct(s)[i] for s in splits], rtol=1e-12)
    # the windowed ratio: 100·sqrt(Σ C²)/sqrt(Σ F²) over the samples of the last second (all 37
    # are within 0.26 s), recomputed here sample by sample
    for i, j in enumerate(puma.joint_names):
        t, v = data[f"/error_rms/{j}"]
        np.testing.assert_array_equal(t, stamps)
        want = [100 * np.sqrt(sum(s.coriolis[i] ** 2 for s in splits[:k + 1]))
                / np.sqrt(sum(s.total[i] ** 2 for s in splits[:k + 1])) for k in range(37)]
        np.testing.assert_allclose(v, want, rtol=1e-9)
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
    colors = static_values(path, "SeriesLines:colors")
    names = static_values(path, "SeriesLines:names")
    # the total reads on the viewer's dark background (13, 13, 13): light, not (40, 40, 40)
    j0 = puma.joint_names[0]
    assert min(rgba(colors[f"/torque/{j0}/total"])[:3]) >= 200
    # each joint's error has a colour of its own, the same on both error plots
    errs = [rgba(colors[f"/error/{j}"]) for j in puma.joint_names]
    assert len(set(errs)) == 6
    assert errs == [rgba(colors[f"/error_rms/{j}"]) for j in puma.joint_names]
    # units in the legend: N·m for the PUMA's revolute joints
    assert names[f"/torque/{j0}/coriolis"] == ["coriolis, N·m"]
    assert names["/tolerance"] == ["5 % tolerance"]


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
    ("connect:0", "port"), ("connect:70000", "port"), ("connect:rerun+http://127.0.0.1:9876/other", "/proxy"),
    ("connect:rerun://10.1.2.3:9876/proxy", "loopback"), ("connect:localhost", "scheme"),
])
def test_bad_targets(target, match):
    with pytest.raises(RerunSinkError, match=match):
        parse_target(target)


def test_target_forms():
    assert parse_target("spawn") == ("spawn", None)
    assert parse_target("connect") == ("connect", rerun_sink.DEFAULT_URL)
    assert parse_target("connect:rerun+http://[::1]:9000/proxy") == ("connect", "rerun+http://[::1]:9000/proxy")
    assert parse_target("save:a/b.rrd") == ("save", "a/b.rrd")
    # a bare port or host:port, as the viewer's own --connect takes; a URL without its /proxy path
    assert parse_target("connect:9877") == ("connect", "rerun+http://127.0.0.1:9877/proxy")
    assert parse_target("connect:localhost:9000") == ("connect", "rerun+http://localhost:9000/proxy")
    assert parse_target("connect:[::1]:9000") == ("connect", "rerun+http://[::1]:9000/proxy")
    assert parse_target("connect:rerun+http://127.0.0.1:9000") == ("connect", "rerun+http://127.0.0.1:9000/proxy")


def test_a_tls_url_to_loopback_is_rewritten_and_said_so():
    # rerun:// is gRPC over TLS; nothing on this machine serves it, so nothing would ever arrive
    url, note = rerun_sink.connect_url("rerun://127.0.0.1:9877/proxy")
    assert url == "rerun+http://127.0.0.1:9877/proxy"
    assert "TLS" in note and url in note
    assert rerun_sink.connect_url("rerun+http://127.0.0.1:9877/proxy")[1] is None


def test_remote_connect_needs_an_explicit_opt_in(monkeypatch):
    monkeypatch.setenv(rerun_sink.ALLOW_REMOTE_ENV, "1")
    assert parse_target("connect:rerun+http://10.1.2.3:9876/proxy")[0] == "connect"
    # a remote rerun:// may really be TLS: kept
    assert rerun_sink.connect_url("rerun://10.1.2.3:443/proxy") == ("rerun://10.1.2.3:443/proxy", None)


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


def test_importing_the_sink_leaves_the_process_environment_as_it_was(tmp_path):
    """No process-wide side effect: the environment after importing rerun (through the sink) and
    making a sink is the one before, a user's own settings included."""
    env = {k: v for k, v in os.environ.items() if k != "CI"}
    env.update(FORCE_RERUN_ANALYTICS="1", TELEMETRY_ENABLED="true")
    code = ("import json, os, sys\n"
            "before = dict(os.environ)\n"
            "from ledyn_ros.viz import rerun_sink\n"
            "assert 'rerun' in sys.modules\n"
            "rerun_sink.RerunSink('save:' + sys.argv[1], ['a']).close()\n"
            "print(json.dumps(dict(os.environ) == before))\n")
    out = subprocess.run([sys.executable, "-c", code, str(tmp_path / "env.rrd")], env=env, capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["true"]


def test_a_viewer_process_gets_the_switches_in_its_own_environment(monkeypatch):
    monkeypatch.setenv("FORCE_RERUN_ANALYTICS", "1")
    monkeypatch.setenv("TELEMETRY_ENABLED", "true")
    monkeypatch.setenv("OTEL_EXPORTER_OTLP_ENDPOINT", "http://203.0.113.1:4317")
    monkeypatch.delenv("CI", raising=False)
    before = dict(os.environ)
    env = rerun_sink.viewer_env()
    assert env["CI"] == "1" and env["TELEMETRY_ENABLED"] == "false" and env["RERUN_APP_ONLY"] == "true"
    assert "FORCE_RERUN_ANALYTICS" not in env and "OTEL_EXPORTER_OTLP_ENDPOINT" not in env
    assert env["PATH"] == os.environ["PATH"]                   # otherwise this process's environment
    assert dict(os.environ) == before                          # which itself is left alone
    assert rerun_sink.viewer_env({"A": "1", "FORCE_RERUN_ANALYTICS": "1"}) == {"A": "1", **rerun_sink.VIEWER_ENV}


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
    from rerun_support import blueprint_views
    path = tmp_path / "bp.rrd"
    with RerunSink(f"save:{path}", puma.joint_names, model=puma) as sink:
        sink.log_split(T0, split_torques(puma, *[np.full(6, 0.4)] * 3))
        sink.log_joint_state(T0, np.full(6, 0.4), np.zeros(6), prefix="state")
    views = blueprint_views(path)
    for j in puma.joint_names:
        assert ("TimeSeries", f"torque/{j}", f"{j}: force parts, N·m") in views
        assert ("TimeSeries", f"state/{j}", f"{j}: q, rad; q̇, rad/s") in views
    assert any(c == "TimeSeries" and o == "error" for c, o, _ in views)
    assert any(c == "TimeSeries" and o == "error_rms" and "RMS(C)/RMS(F)" in n for c, o, n in views)
    assert any(c == "3D" and o == "arm" for c, o, _ in views)
    # tab names: no "state state"
    assert rerun_sink.blueprint_tab_names(puma.joint_names, ["state"], with_pose=True) == [
        "force parts", "Coriolis error", "joint state", "arm in 3D"]


def test_units_follow_the_joint_type_and_the_sim_effort_has_its_own_plot(tmp_path):
    from rerun_support import blueprint_views
    m = load_model("stanford")                     # joint 3 is prismatic: N, m, m/s
    path = tmp_path / "units.rrd"
    with RerunSink(f"save:{path}", m.joint_names, model=m) as sink:
        sink.log_split(T0, split_torques(m, *[np.full(6, 0.4)] * 3))
        sink.log_joint_state(T0, np.full(6, 0.4), np.zeros(6), effort=np.ones(6), prefix="sim")
    views = blueprint_views(path)
    j3, j2 = m.joint_names[2], m.joint_names[1]
    assert ("TimeSeries", f"torque/{j3}", f"{j3}: force parts, N") in views
    assert ("TimeSeries", f"torque/{j2}", f"{j2}: force parts, N·m") in views
    assert ("TimeSeries", f"sim/{j3}", f"{j3}: q, m; q̇, m/s") in views
    # effort (hundreds of N·m) on a plot of its own, not on the axis of q and q̇
    assert ("TimeSeries", f"sim/{j2}", f"{j2}: effort, N·m") in views
    contents = blueprint_contents(path)
    assert contents[f"{j2}: effort, N·m"] == ["+ $origin/effort"]
    assert contents[f"{j2}: q, rad; q̇, rad/s"] == ["+ $origin/q", "+ $origin/qd"]
    names = static_values(path, "SeriesLines:names")
    assert names[f"/sim/{j3}/qd"] == [f"{j3} q̇, m/s"]


def test_error_plots_have_a_fixed_range_and_live_plots_a_window(tmp_path, puma):
    path = tmp_path / "range.rrd"
    with RerunSink(f"save:{path}", puma.joint_names) as sink:
        sink.log_split(T0, split_torques(puma, *[np.full(6, 0.4)] * 3))
    props = view_properties(path)
    err = props["Coriolis/centripetal error |C/F|·100 per sample, % (report §4.2; 5 % line)"]
    assert err["ScalarAxis:range"] == [[0.0, 100.0]]
    assert not any("VisibleTimeRanges:ranges" in v for v in props.values())   # a file: all of it
    live = tmp_path / "live_window.rrd"
    with RerunSink(f"save:{live}", puma.joint_names, window_s=10.0) as sink:   # what a live sink uses
        sink.log_split(T0, split_torques(puma, *[np.full(6, 0.4)] * 3))
    ranges = [v["VisibleTimeRanges:ranges"] for v in view_properties(live).values() if "VisibleTimeRanges:ranges" in v]
    assert len(ranges) == 8                      # six force plots, two error plots
    r = ranges[0][0]
    assert r == {"timeline": "stamp", "range": {"start": -10_000_000_000, "end": 0}}   # cursor-relative
    assert rerun_sink.LIVE_WINDOW_S == 10.0


def test_a_joint_state_only_sink_gets_no_torque_tabs_once_it_logs(tmp_path):
    from rerun_support import blueprint_views
    m = load_model("planar2")
    path = tmp_path / "sim.rrd"
    with RerunSink(f"save:{path}", m.joint_names) as sink:
        sink.log_joint_state(T0, [0.1, 0.2], [0.0, 0.0])
    reader_views = blueprint_views(path)           # every blueprint sent, the last active
    assert ("TimeSeries", f"sim/{m.joint_names[0]}", f"{m.joint_names[0]}: q, rad; q̇, rad/s") in reader_views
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
    log = tmp_path / "ran"
    fake.write_text(f"#!/bin/sh\necho \"$*\" >> {log}\nexit 1\n")
    fake.chmod(0o755)
    monkeypatch.setattr(rerun_sink, "display_problem", lambda environ=None: None)
    monkeypatch.setattr(rerun_sink, "viewer_executable", lambda: str(fake))
    monkeypatch.setattr(rerun_sink, "SPAWN_PORT", _free_port())
    with pytest.raises(RerunSinkError, match="spawn"):
        RerunSink("spawn", ["a"])
    assert log.exists()                         # the executable was run (and failed)


# ---- real viewer processes: the rerun executable of the rerun-sdk wheel -----------------------

def test_spawn_starts_the_viewer_executable_and_streams_to_it(tmp_path, monkeypatch):
    """spawn runs the wheel's viewer binary with the sink's port and connects this recording to it.
    No window can open here, so the executable is started through a shim that records its command
    line and then execs the real binary with the same arguments plus --save (the viewer's own
    headless mode: it serves gRPC as a viewer does and writes what it receives)."""
    import psutil
    real = real_viewer()
    out, argv = tmp_path / "spawned.rrd", tmp_path / "argv"
    shim = tmp_path / "rerun"
    envfile = tmp_path / "env"
    shim.write_text(f'#!/bin/sh\necho "$$ $*" >> {argv}\nenv > {envfile}\nexec {real} "$@" --save {out}\n')
    shim.chmod(0o755)
    port = _free_port()
    monkeypatch.setattr(rerun_sink, "display_problem", lambda environ=None: None)  # no window here
    monkeypatch.setattr(rerun_sink, "viewer_executable", lambda: str(shim))
    monkeypatch.setattr(rerun_sink, "SPAWN_PORT", port)
    monkeypatch.setenv("FORCE_RERUN_ANALYTICS", "1")           # a user's override: not for our viewer
    monkeypatch.delenv("CI", raising=False)
    m = load_model("planar2")
    s = split_torques(m, [0.1, 0.2], [1.0, 1.0], [1.0, 1.0])
    sink = RerunSink("spawn", m.joint_names, recording_name="spawned")
    child_env = dict(line.split("=", 1) for line in envfile.read_text().splitlines() if "=" in line)
    assert child_env.get("CI") == "1" and child_env.get("TELEMETRY_ENABLED") == "false", child_env
    assert "FORCE_RERUN_ANALYTICS" not in child_env
    assert os.environ["FORCE_RERUN_ANALYTICS"] == "1" and "CI" not in os.environ     # ours unchanged
    viewer = None
    try:
        lines = [ln.split(" ", 1) for ln in argv.read_text().splitlines()]
        started = [(int(pid), args) for pid, args in lines if f"--port={port}" in args]
        assert len(started) == 1, lines
        viewer = psutil.Process(started[0][0])
        assert os.path.samefile(viewer.exe(), real)            # the real binary, running
        for i in range(5):
            sink.log_split(T0 + i * 10_000_000, s)
        sink.close()
        assert sink.close_error is None
        wait_rows(out, f"/torque/{m.joint_names[0]}/total", 5)
    finally:
        sink.close()
        if viewer is not None:
            import signal
            viewer.send_signal(signal.SIGINT)
            viewer.wait(timeout=30)
    t, v = read_scalars(out)[f"/torque/{m.joint_names[0]}/total"]
    assert list(t) == [T0 + i * 10_000_000 for i in range(5)] and v[0] == pytest.approx(s.total[0])


def test_a_lost_viewer_is_reported_and_a_new_one_gets_styling_blueprint_and_data(tmp_path, monkeypatch):
    monkeypatch.setattr(rerun_sink, "HEALTH_PERIOD_S", 0.2)
    monkeypatch.setattr(rerun_sink, "RECONNECT_PERIOD_S", 0.2)
    m = load_model("planar2")
    s = split_torques(m, [0.1, 0.2], [1.0, 1.0], [1.0, 1.0])
    port = _free_port()
    first = SavingViewer(tmp_path / "first.rrd", port)
    sink = None
    second = None
    try:
        sink = RerunSink(f"connect:{port}", m.joint_names, recording_name="planar2 test run")
        assert sink.status == f"streaming to rerun+http://127.0.0.1:{port}/proxy"
        i = 0

        def log_until(cond, timeout_s=60.0):
            nonlocal i
            deadline = time.monotonic() + timeout_s
            while not cond():
                assert time.monotonic() < deadline, sink.status
                sink.log_split(T0 + i * 10_000_000, s)
                i += 1
                time.sleep(0.01)
        log_until(lambda: i >= 20)
        wait_rows(first.path, f"/torque/{m.joint_names[0]}/total", 20)
        first.stop()                                           # the viewer goes away
        log_until(lambda: sink.lost)
        assert sink.status.startswith(f"lost: no viewer at rerun+http://127.0.0.1:{port}/proxy")
        log_until(lambda: sink.counts["dropped"] > 0)
        assert "dropped" in sink.status
        second = SavingViewer(tmp_path / "second.rrd", port)    # a new viewer at the same place
        log_until(lambda: not sink.lost)
        assert sink.counts["reconnects"] == 1 and "1 reconnect(s)" in sink.status
        resumed = i
        log_until(lambda: i >= resumed + 20)
        sink.close()
        wait_rows(second.path, f"/torque/{m.joint_names[0]}/total", 20)
    finally:
        if sink is not None:
            sink.close()
        first.stop()
        if second is not None:
            second.stop()
    got = read_scalars(tmp_path / "second.rrd")
    t = got[f"/torque/{m.joint_names[0]}/total"][0]
    assert len(t) >= 20 and set(T0 + k * 10_000_000 for k in range(resumed, resumed + 20)) <= set(t)
    ents = read_entities(tmp_path / "second.rrd")
    assert ents[f"/torque/{m.joint_names[0]}/total"]["static"]       # styling re-sent
    assert "SeriesLines:colors" in ents["/tolerance"]["components"]
    assert has_blueprint(tmp_path / "second.rrd")                    # and the layout
    assert "/__properties" in ents                                   # and the recording's name
    assert len(read_scalars(tmp_path / "first.rrd")[f"/torque/{m.joint_names[0]}/total"][0]) >= 20


def test_decimation_logs_at_most_max_rate_hz_of_stamp_time(tmp_path, puma):
    path = tmp_path / "dec.rrd"
    s = split_torques(puma, *[np.full(6, 0.4)] * 3)
    with RerunSink(f"save:{path}", puma.joint_names, max_rate_hz=100.0) as sink:
        kept = [sink.log_split(T0 + k * 1_000_000, s) for k in range(1000)]      # 1 s at 1 kHz
        # a stamp going backwards (a restarted source) is kept, and decimation restarts from it
        assert sink.log_split(T0 - 5_000_000, s) and not sink.log_split(T0 - 4_000_000, s)
        assert sink.counts["decimated"] == 900 + 1
    assert sum(kept) == 100 and kept[0] and kept[10] and not any(kept[1:10])
    t = read_scalars(path)[f"/torque/{puma.joint_names[0]}/total"][0]
    assert len(t) == 101 and np.all(np.diff(np.sort(t))[1:] >= 10_000_000)
    with pytest.raises(RerunSinkError, match="max_rate_hz"):
        RerunSink(f"save:{tmp_path / 'x.rrd'}", puma.joint_names, max_rate_hz=-1.0)


def test_log_sample_is_checked_in_the_sender_and_a_bad_one_is_counted(tmp_path, puma):
    path = tmp_path / "sample.rrd"
    q, qd = np.full(6, 0.3), np.full(6, -0.2)
    s = split_torques(puma, q, qd, np.zeros(6))
    err = list(error_pct(s))
    with RerunSink(f"save:{path}", puma.joint_names, model=puma) as sink:
        assert sink.log_sample(T0, list(s.inertial), list(s.coriolis), list(s.gravity), list(s.total), err,
                               list(q), list(qd))
        sink.log_sample(T0 + 1, [np.nan] * 6, list(s.coriolis), list(s.gravity), list(s.total), err, q, qd)
        sink.log_sample(T0 + 2, list(s.inertial), list(s.coriolis), list(s.gravity), list(s.total), err,
                        [0.0] * 5, qd)
        sink.log_sample(T0 + 3, list(s.inertial), list(s.coriolis), list(s.gravity), list(s.total), err, q, qd)
        sink.flush()
        assert sink.counts["rejected"] == 2 and "q" in sink.last_rejection
        assert "2 rejected" in sink.status
    data = read_scalars(path)
    j = puma.joint_names[4]
    assert list(data[f"/torque/{j}/coriolis"][0]) == [T0, T0 + 3]
    assert data[f"/torque/{j}/coriolis"][1][0] == s.coriolis[4]
    assert list(data[f"/state/{j}/q"][1]) == [0.3, 0.3]
    np.testing.assert_allclose(data[f"/error/{j}"][1], [err[4]] * 2)


def test_markers_draw_each_sample_as_a_point_too(tmp_path):
    m = load_model("planar2")
    path = tmp_path / "markers.rrd"
    with RerunSink(f"save:{path}", m.joint_names, markers=True) as sink:
        sink.log_split(T0, split_torques(m, [0.1, 0.2], [1.0, 1.0], [1.0, 1.0]))
    ents = read_entities(path)
    comps = ents[f"/torque/{m.joint_names[0]}/total"]["components"]
    assert {"SeriesLines:colors", "SeriesPoints:colors", "SeriesPoints:markers"} <= comps


def test_two_sinks_with_one_recording_id_write_one_recording(tmp_path):
    m = load_model("planar2")
    a, b = tmp_path / "node.rrd", tmp_path / "sim.rrd"
    with RerunSink(f"save:{a}", m.joint_names, recording_id="shared-run-1", recording_name="node") as node, \
            RerunSink(f"save:{b}", m.joint_names, recording_id="shared-run-1") as sim:
        node.log_split(T0, split_torques(m, [0.1, 0.2], [1.0, 1.0], [1.0, 1.0]))
        sim.log_joint_state(T0, [0.1, 0.2], [1.0, 1.0])
    from rerun.chunk import RrdReader
    ids = {st.recording_id for f in (a, b) for st in RrdReader(str(f)).recordings()}
    assert ids == {"shared-run-1"}
