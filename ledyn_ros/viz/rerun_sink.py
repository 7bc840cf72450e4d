"""Live plots of the split joint forces in Rerun (rerun-sdk 0.41, pinned): the one module that
imports rerun, so an API change between Rerun releases touches nothing else.

    sink = RerunSink("save:out/run.rrd", model.joint_names, model=model)
    sink.log_split(stamp_ns, split, error_pct)       # split: .inertial .coriolis .gravity .total
    sink.log_joint_state(stamp_ns, q, qd, effort)    # and the arm's pose in 3D when model is given
    sink.log_batch(stamps_ns, split_batch, error_pct_batch)   # offline data, sent as columns
    sink.close()

Entity tree (one timeline, ``stamp``, the ROS message stamps):
    torque/<joint>/{inertial,coriolis,gravity,total}   the three parts of eq. (2) and their sum
    error/<joint>                                      |(f2 − f1)/f2|·100 of §4.2, %
    <prefix>/<joint>/{q,qd,effort}                     a joint state (prefix "sim" by default)
    arm/<link>                                         link frames H_l = A_1…A_l (report §2)
    arm/skeleton                                       a line through the joint origins
Styling is logged once as static; samples are buffered and sent as columns (``send_columns``) by
a background thread every FLUSH_PERIOD_S (or at FLUSH_ROWS samples), so a 1 kHz node pays a few
microseconds per sample in its own thread, not one rerun call per joint and part.
"""
from __future__ import annotations

import ipaddress
import os
import socket
import sys
import threading
import uuid
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

from ..dynamics.errors import LedynError

# No usage data leaves this machine. rerun-sdk 0.41: OpenTelemetry export runs only with
# TELEMETRY_ENABLED=true, and the native analytics (re_analytics) switch off when CI is set unless
# FORCE_RERUN_ANALYTICS is; a spawned viewer inherits this environment. Set before rerun loads.
NO_TELEMETRY_ENV = {"TELEMETRY_ENABLED": "false", "CI": "1"}
SCRUBBED_ENV = ("FORCE_RERUN_ANALYTICS", "RERUN_TELEMETRY_ENDPOINT", "OTEL_EXPORTER_OTLP_ENDPOINT")


def disable_telemetry(environ=os.environ) -> None:
    """Switch off every kind of Rerun usage reporting in ``environ`` (idempotent)."""
    for key in SCRUBBED_ENV:
        environ.pop(key, None)
    environ.update(NO_TELEMETRY_ENV)


disable_telemetry()
import rerun as rr  # noqa: E402  (after the environment is made safe)
import rerun.blueprint as rrb  # noqa: E402

RERUN_VERSION = "0.41.0"
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"
SPAWN_PORT = 9876
URL_SCHEMES = ("rerun", "rerun+http", "rerun+https")
ALLOW_REMOTE_ENV = "LEDYN_RERUN_ALLOW_REMOTE"   # "1": allow a connect:<url> to a non-loopback host
TIMELINE = "stamp"
PARTS = ("inertial", "coriolis", "gravity", "total")
PART_COLORS = {"inertial": (31, 119, 180), "coriolis": (214, 39, 40), "gravity": (44, 160, 44),
               "total": (40, 40, 40)}
STATE_FIELDS = ("q", "qd", "effort")
STATE_COLORS = {"q": (31, 119, 180), "qd": (255, 127, 14), "effort": (148, 103, 189)}
ERROR_COLOR = (214, 39, 40)
FLUSH_PERIOD_S = 0.1           # s between two sends of the buffered samples (live plots lag this much)
FLUSH_ROWS = 500               # or sooner, when this many samples are waiting
CLOSE_TIMEOUT_S = 2.0         # close() waits this long for a viewer to take what is left
POSE_PERIOD_S = 1.0 / 30.0     # the 3D pose is logged at most this often in stamp time


class RerunSinkError(LedynError):
    """A bad target, bad arguments or data, or a sink that cannot be opened. Names the field."""

    def __init__(self, message: str, *, field: str | None = None):
        self.field = field
        super().__init__(f"rerun sink {field}: {message}" if field else f"rerun sink: {message}")


# ----------------------------------------------------------------------------------- targets

def _is_loopback(host: str) -> bool:
    if host in ("localhost", "localhost.localdomain"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def parse_target(target: str) -> tuple[str, str | None]:
    """("spawn", None), ("connect", url) or ("save", path) from a target string; RerunSinkError
    if it is none of ``spawn``, ``connect``, ``connect:<url>``, ``save:<path.rrd>``."""
    if not isinstance(target, str) or not target.strip():
        raise RerunSinkError("must be 'spawn', 'connect', 'connect:<url>' or 'save:<path.rrd>', "
                             f"got {target!r}", field="target")
    target = target.strip()
    kind, _, rest = target.partition(":")
    if kind == "spawn" and not rest:
        return "spawn", None
    if kind == "connect":
        url = rest.strip() or DEFAULT_URL
        parts = urlsplit(url)
        if parts.scheme not in URL_SCHEMES or not parts.hostname:
            raise RerunSinkError(f"URL must look like {DEFAULT_URL} (scheme one of {URL_SCHEMES}), "
                                 f"got {url!r}", field="target")
        try:
            parts.port  # noqa: B018  (raises on a bad port)
        except ValueError:
            raise RerunSinkError(f"bad port in {url!r}", field="target") from None
        if not _is_loopback(parts.hostname) and os.environ.get(ALLOW_REMOTE_ENV) != "1":
            raise RerunSinkError(f"host {parts.hostname!r} is not loopback; only 127.0.0.1/::1/"
                                 f"localhost are allowed unless {ALLOW_REMOTE_ENV}=1", field="target")
        return "connect", url
    if kind == "save":
        path = rest.strip()
        if not path:
            raise RerunSinkError("'save:' needs a path, e.g. save:out/run.rrd", field="target")
        if not path.endswith(".rrd"):
            raise RerunSinkError(f"the recording file must end in .rrd, got {path!r}", field="target")
        return "save", path
    raise RerunSinkError("must be 'spawn', 'connect', 'connect:<url>' or 'save:<path.rrd>', "
                         f"got {target!r}", field="target")


def _probe_viewer(url: str, timeout_s: float = 1.0) -> None:
    """Fail now, clearly, when nothing listens at ``url`` (else Rerun retries in the background
    and a later close() waits seconds for a viewer that never comes)."""
    parts = urlsplit(url)
    port = parts.port or (443 if parts.scheme == "rerun+https" else 9876)
    try:
        with socket.create_connection((parts.hostname, port), timeout=timeout_s):
            pass
    except OSError as e:
        raise RerunSinkError(f"no Rerun viewer listens at {url} ({e.strerror or e}); start one "
                             f"(`rerun`) or use 'save:<path.rrd>'", field="target") from None


def display_problem(environ=os.environ) -> str | None:
    """Why a viewer window cannot open here (None: it may). Linux only: no DISPLAY/WAYLAND_DISPLAY,
    or a local one whose socket does not exist (checked, so that headless fails at once)."""
    if sys.platform != "linux":
        return None
    wayland, x11 = environ.get("WAYLAND_DISPLAY"), environ.get("DISPLAY")
    if wayland:
        sock = Path(wayland) if wayland.startswith("/") else Path(environ.get("XDG_RUNTIME_DIR", "/run/user")) / wayland
        if sock.exists():
            return None
        if not x11:
            return f"WAYLAND_DISPLAY={wayland} but {sock} does not exist"
    if not x11:
        return "no display (DISPLAY and WAYLAND_DISPLAY unset: headless)"
    host, _, rest = x11.partition(":")
    if host in ("", "unix"):                    # a local X server listens on /tmp/.X11-unix/X<n>
        number = rest.split(".")[0]
        if not (number.isdigit() and Path(f"/tmp/.X11-unix/X{number}").exists()):
            return f"DISPLAY={x11} but no X server socket /tmp/.X11-unix/X{number}"
    return None


def _viewer_executable() -> str | None:
    """The viewer binary shipped in the rerun-sdk wheel (so spawning works without PATH)."""
    try:
        import rerun_cli
    except ImportError:
        return None
    exe = Path(rerun_cli.__file__).with_name("rerun")
    return str(exe) if exe.is_file() and os.access(exe, os.X_OK) else None


def _entity_part(name: str) -> str:
    return rr.escape_entity_path_part(name)


# ----------------------------------------------------------------------------------- blueprint

def make_blueprint(joint_names, state_prefixes=(), with_pose: bool = False,
                   with_split: bool = True) -> rrb.Blueprint:
    """One plot per joint of its four force parts, one plot of every joint's error, the joint
    states (one plot per joint and prefix) and, with a model, the arm in 3D; as tabs."""
    joints = [_entity_part(j) for j in joint_names]
    torque = rrb.Grid(*[rrb.TimeSeriesView(origin=f"torque/{j}", name=f"{name} force parts")
                        for j, name in zip(joints, joint_names)], name="torques")
    error = rrb.TimeSeriesView(origin="error", name="Coriolis/centripetal error % (§4.2)")
    tabs = [torque, error] if with_split else []
    for prefix in state_prefixes:
        tabs.append(rrb.Grid(*[rrb.TimeSeriesView(origin=f"{prefix}/{j}", name=f"{prefix} {name}")
                               for j, name in zip(joints, joint_names)], name=f"{prefix} state"))
    if with_pose:
        tabs.append(rrb.Spatial3DView(origin="arm", name="arm pose"))
    return rrb.Blueprint(rrb.Tabs(*tabs), collapse_panels=True)


# ----------------------------------------------------------------------------------- validation

def _stamp(value, field: str) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise RerunSinkError(f"must be an integer number of nanoseconds, got {value!r}", field=field)
    if value < 0 or value >= 2 ** 63:
        raise RerunSinkError(f"must be in [0, 2^63) ns, got {value}", field=field)
    return int(value)


def _vector(value, n: int, field: str, finite: bool = True, batch: int | None = None) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise RerunSinkError(f"must be numbers, got {type(value).__name__}", field=field) from None
    shape = (n,) if batch is None else (batch, n)
    if a.shape != shape:
        raise RerunSinkError(f"must have shape {shape}, got {a.shape}", field=field)
    if finite and not np.all(np.isfinite(a)):
        raise RerunSinkError("contains NaN or inf", field=field)
    return a


def _split_parts(split, n: int, batch: int | None, field: str) -> dict[str, np.ndarray]:
    out = {}
    for part in PARTS:
        if not hasattr(split, part):
            raise RerunSinkError(f"has no '{part}' (expected .inertial .coriolis .gravity .total)",
                                 field=field)
        out[part] = _vector(getattr(split, part), n, f"{field}.{part}", batch=batch)
    return out


def _errors(error_pct, n: int, batch: int | None, field: str) -> np.ndarray | None:
    if error_pct is None:
        return None
    e = _vector(error_pct, n, field, finite=False, batch=batch)
    if np.any(np.isnan(e)) or np.any(e < 0):
        raise RerunSinkError("must be ≥ 0 (NaN is not an error value)", field=field)
    # +inf (f2 = 0 with a Coriolis part) has no place on a plot: leave a gap there
    return np.where(np.isfinite(e), e, np.nan)


# ----------------------------------------------------------------------------------- the sink

class _Columns:
    """Samples of one group of entities waiting to be sent as columns."""

    def __init__(self):
        self.stamps: list[int] = []
        self.values: dict[str, list[np.ndarray]] = {}

    def add(self, stamp: int, **arrays):
        self.stamps.append(stamp)
        for k, v in arrays.items():
            self.values.setdefault(k, []).append(v)

    def take(self):
        stamps, values = np.asarray(self.stamps, dtype=np.int64), {
            k: np.stack(v) for k, v in self.values.items()}
        self.stamps, self.values = [], {}
        return stamps, values


class RerunSink:
    """Stream the split joint forces (and joint states, and the pose) of one arm to Rerun.

    target: "spawn" (start a viewer; needs a display), "connect" (a viewer at the default URL on
    127.0.0.1), "connect:<url>" (loopback only unless LEDYN_RERUN_ALLOW_REMOTE=1) or
    "save:<path.rrd>". model (optional, a RobotModel with these joints) adds the 3D pose.
    Not thread-safe: call from one thread (the node's executor thread).
    """

    def __init__(self, target: str, joint_names, app_id: str = "ledyn_ros",
                 recording_name: str | None = None, *, model=None):
        self.kind, self.where = parse_target(target)
        names = list(joint_names) if isinstance(joint_names, (list, tuple)) else None
        if not names or not all(isinstance(j, str) and j for j in names):
            raise RerunSinkError(f"must be a non-empty list of names, got {joint_names!r}",
                                 field="joint_names")
        if len(set(names)) != len(names):
            raise RerunSinkError(f"has duplicates: {names}", field="joint_names")
        if not isinstance(app_id, str) or not app_id:
            raise RerunSinkError(f"must be a non-empty string, got {app_id!r}", field="app_id")
        if recording_name is not None and not isinstance(recording_name, str):
            raise RerunSinkError(f"must be a string or None, got {recording_name!r}",
                                 field="recording_name")
        if model is not None and not (hasattr(model, "joint_names") and hasattr(model, "links")):
            raise RerunSinkError(f"must be a RobotModel (load_model), got {type(model).__name__}",
                                 field="model")
        if model is not None and list(model.joint_names) != names:
            raise RerunSinkError(f"model joints {list(model.joint_names)} differ from {names}",
                                 field="model")
        self.joint_names = names
        self.n = len(names)
        self.model = model
        self._joints = [_entity_part(j) for j in names]
        self._links = [_entity_part(l.name) for l in model.links] if model is not None else []
        self._state_prefixes: list[str] = []
        self._split_buf = _Columns()
        self._state_bufs: dict[str, _Columns] = {}
        self._pose_buf = _Columns()
        self._last_pose_ns: int | None = None
        self.error: str | None = None          # set when the background sender failed
        self._split_seen = False
        self._blueprint_split = True
        self._closed = False
        self.close_error: str | None = None
        self.path = Path(self.where) if self.kind == "save" else None

        self.rec = rr.RecordingStream(app_id, recording_id=uuid.uuid4(), send_properties=True)
        # Only the message stamps are time here: no wall-clock or tick timelines.
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        self._open_sink()
        if recording_name:
            self.rec.send_recording_name(recording_name)
        self._log_static()
        self._send_blueprint()
        self._start_sender()

    # ---- setup
    def _open_sink(self):
        blueprint = make_blueprint(self.joint_names, with_pose=self.model is not None)
        if self.kind == "save":
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                if self.path.is_dir():
                    raise OSError(f"{self.path} is a directory")
                with open(self.path, "ab"):
                    pass  # fail here, with a clear message, if the file cannot be written
                self.rec.save(self.path, default_blueprint=blueprint)
            except (OSError, RuntimeError) as e:
                raise RerunSinkError(f"cannot write {self.path}: {e}", field="target") from None
        elif self.kind == "connect":
            _probe_viewer(self.where)
            try:
                self.rec.connect_grpc(self.where, default_blueprint=blueprint)
            except (RuntimeError, ValueError) as e:
                raise RerunSinkError(f"cannot connect to {self.where}: {e}", field="target") from None
        else:
            problem = display_problem()
            if problem:
                raise RerunSinkError(f"'spawn' needs a display: {problem}. Use 'save:<path.rrd>' and "
                                     "open the file later, or 'connect' to a viewer started elsewhere.",
                                     field="target")
            exe = _viewer_executable()
            try:
                rr.spawn(port=SPAWN_PORT, connect=False, executable_path=exe, hide_welcome_screen=True)
            except (RuntimeError, OSError) as e:
                raise RerunSinkError(f"cannot spawn the viewer: {e}", field="target") from None
            url = f"rerun+http://127.0.0.1:{SPAWN_PORT}/proxy"
            try:
                _probe_viewer(url)
            except RerunSinkError:
                raise RerunSinkError(f"the spawned viewer does not listen at {url} (it could not "
                                     "open a window?); use 'save:<path.rrd>'", field="target") from None
            self.rec.connect_grpc(url, default_blueprint=blueprint)

    def _send_blueprint(self):
        """The layout of what has been logged (before anything: the force parts and the pose);
        a sink that only ever logs joint states (the sim arm) gets no empty torque tabs."""
        split = self._split_seen or not self._state_prefixes
        self._blueprint_split = split
        self.rec.send_blueprint(make_blueprint(self.joint_names, self._state_prefixes,
                                               with_pose=self.model is not None, with_split=split),
                                make_active=True, make_default=True)

    def _log_static(self):
        log = self.rec.log
        for j, name in zip(self._joints, self.joint_names):
            for part in PARTS:
                log(f"torque/{j}/{part}", rr.SeriesLines(colors=[PART_COLORS[part]], names=[part],
                                                         widths=[2.0 if part == "total" else 1.5]),
                    static=True)
            log(f"error/{j}", rr.SeriesLines(colors=[ERROR_COLOR], names=[f"{name} error %"]),
                static=True)
        if self.model is not None:
            log("arm", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
            log("arm/base", rr.Points3D([[0.0, 0.0, 0.0]], radii=[0.03], colors=[(90, 90, 90)]),
                static=True)
            for link in self._links:
                log(f"arm/{link}", rr.TransformAxes3D(0.08), static=True)

    def _log_state_static(self, prefix: str):
        for j, name in zip(self._joints, self.joint_names):
            for fld in STATE_FIELDS:
                self.rec.log(f"{prefix}/{j}/{fld}",
                             rr.SeriesLines(colors=[STATE_COLORS[fld]], names=[f"{name} {fld}"]),
                             static=True)

    # ---- logging
    def _check_open(self):
        if self._closed:
            raise RerunSinkError("is closed")
        if self.error is not None:
            raise RerunSinkError(f"streaming failed: {self.error}")

    def _note_split(self):
        if not self._split_seen:
            self._split_seen = True
            if not self._blueprint_split:
                self._send_blueprint()

    def _pending(self) -> int:
        return len(self._split_buf.stamps) + sum(len(b.stamps) for b in self._state_bufs.values())

    def log_split(self, stamp_ns: int, split, error_pct=None) -> None:
        """One computed sample: the four parts per joint (and the §4.2 error, when given)."""
        self._check_open()
        t = _stamp(stamp_ns, "stamp_ns")
        parts = _split_parts(split, self.n, None, "split")
        err = _errors(error_pct, self.n, None, "error_pct")
        if err is None:
            err = np.full(self.n, np.nan)
        self._note_split()
        with self._lock:
            self._split_buf.add(t, error=err, **parts)
            full = self._pending() >= FLUSH_ROWS
        if full:
            self._wake.set()

    def log_joint_state(self, stamp_ns: int, q, qd, effort=None, prefix: str = "sim") -> None:
        """A joint state under ``<prefix>/<joint>/{q,qd,effort}``; with a model also the pose."""
        self._check_open()
        t = _stamp(stamp_ns, "stamp_ns")
        if not isinstance(prefix, str) or not prefix or prefix.strip("/") in ("torque", "error", "arm"):
            raise RerunSinkError(f"must be a non-empty name other than torque/error/arm, got {prefix!r}",
                                 field="prefix")
        prefix = "/".join(_entity_part(p) for p in prefix.strip("/").split("/") if p)
        q = _vector(q, self.n, "q")
        qd = _vector(qd, self.n, "qd")
        eff = np.full(self.n, np.nan) if effort is None else _vector(effort, self.n, "effort")
        if prefix not in self._state_bufs:
            self._log_state_static(prefix)
            self._state_prefixes.append(prefix)
            self._send_blueprint()
            with self._lock:
                self._state_bufs[prefix] = _Columns()
        with self._lock:
            self._state_bufs[prefix].add(t, q=q, qd=qd, effort=eff)
            if self.model is not None and (self._last_pose_ns is None or t < self._last_pose_ns
                                           or t - self._last_pose_ns >= POSE_PERIOD_S * 1e9):
                self._last_pose_ns = t
                self._pose_buf.add(t, q=q)
            full = self._pending() >= FLUSH_ROWS
        if full:
            self._wake.set()

    def log_batch(self, stamps_ns, split_batch, error_pct_batch=None) -> None:
        """Offline data: N samples at once (split parts (N, n)), sent as columns."""
        self._check_open()
        try:
            stamps = np.asarray(stamps_ns)
        except (TypeError, ValueError):
            raise RerunSinkError("must be integers", field="stamps_ns") from None
        if stamps.ndim != 1 or stamps.size == 0 or not np.issubdtype(stamps.dtype, np.integer):
            raise RerunSinkError(f"must be a non-empty 1-D array of integer ns, got shape "
                                 f"{stamps.shape} dtype {stamps.dtype}", field="stamps_ns")
        if np.any(stamps < 0):
            raise RerunSinkError("must be ≥ 0", field="stamps_ns")
        N = stamps.size
        parts = _split_parts(split_batch, self.n, N, "split_batch")
        err = _errors(error_pct_batch, self.n, N, "error_pct_batch")
        self._note_split()
        self.flush()
        with self._send_lock:
            self._send_split(stamps.astype(np.int64), parts, err)

    # ---- sending: a background thread sends what is buffered every FLUSH_PERIOD_S (rerun's
    # calls release the GIL, so a 1 kHz caller is not held up by them; measured, see doc/demo.md)
    def _start_sender(self):
        self._lock = threading.Lock()          # the buffers
        self._send_lock = threading.Lock()     # one sender at a time, so chunks keep their order
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._send_loop, name="rerun-sink", daemon=True)
        self._thread.start()

    def _send_loop(self):
        while not self._stop.is_set():
            self._wake.wait(FLUSH_PERIOD_S)
            self._wake.clear()
            try:
                self.flush()
            except Exception as e:  # noqa: BLE001 - reported to the caller on its next call
                self.error = f"{type(e).__name__}: {e}"
                return

    def _time(self, stamps):
        return [rr.TimeColumn(TIMELINE, timestamp=np.asarray(stamps, dtype="datetime64[ns]"))]

    def _send_split(self, stamps, parts, err):
        idx = self._time(stamps)
        for i, j in enumerate(self._joints):
            for part in PARTS:
                self.rec.send_columns(f"torque/{j}/{part}", indexes=idx,
                                      columns=rr.Scalars.columns(scalars=parts[part][:, i]))
            if err is not None:
                self.rec.send_columns(f"error/{j}", indexes=idx,
                                      columns=rr.Scalars.columns(scalars=err[:, i]))

    def _send_pose(self, stamps, q):
        from ..dynamics import link_transforms
        H = link_transforms(self.model, q)                      # (N, n, 4, 4)
        idx = self._time(stamps)
        for i, link in enumerate(self._links):
            self.rec.send_columns(f"arm/{link}", indexes=idx, columns=rr.Transform3D.columns(
                translation=H[:, i, :3, 3], mat3x3=H[:, i, :3, :3]))
        origins = np.concatenate([np.zeros((len(stamps), 1, 3)), H[:, :, :3, 3]], axis=1)
        for t, pts in zip(stamps, origins):   # a strip per sample (few: the pose is throttled)
            self.rec.set_time(TIMELINE, timestamp=np.datetime64(int(t), "ns"))
            self.rec.log("arm/skeleton", rr.LineStrips3D([pts], radii=[0.01], colors=[(70, 70, 200)]))
        self.rec.reset_time()

    def flush(self) -> None:
        """Send every buffered sample now (the background thread does this on its own)."""
        with self._send_lock:
            with self._lock:
                split = self._split_buf.take() if self._split_buf.stamps else None
                states = {p: b.take() for p, b in self._state_bufs.items() if b.stamps}
                pose = self._pose_buf.take() if self._pose_buf.stamps else None
            self._send_buffered(split, states, pose)

    def _send_buffered(self, split, states, pose) -> None:
        if split is not None:
            stamps, v = split
            err = v.pop("error")
            self._send_split(stamps, v, None if np.all(np.isnan(err)) else err)
        for prefix, (stamps, v) in states.items():
            idx = self._time(stamps)
            for i, j in enumerate(self._joints):
                for fld in STATE_FIELDS:
                    col = v[fld][:, i]
                    if fld == "effort" and np.all(np.isnan(col)):
                        continue
                    self.rec.send_columns(f"{prefix}/{j}/{fld}", indexes=idx,
                                          columns=rr.Scalars.columns(scalars=col))
        if pose is not None:
            stamps, v = pose
            self._send_pose(stamps, v["q"])

    def close(self) -> None:
        """Send what is buffered, finish the file (or the connection). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=CLOSE_TIMEOUT_S)
        try:
            self.flush()
        except Exception as e:  # noqa: BLE001 - close() never raises; what it lost is in close_error
            self.close_error = f"{type(e).__name__}: {e}"
        try:
            self.rec.flush(timeout_sec=CLOSE_TIMEOUT_S)
        except RuntimeError as e:
            # no viewer at the URL: what is buffered is dropped; don't wait Rerun's 5 s for it
            self.close_error = str(e)
            threading.Thread(target=self.rec.disconnect, name="rerun-disconnect", daemon=True).start()
            return
        self.rec.disconnect()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


# ----------------------------------------------------------------------------------- reading back

def read_scalars(path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """Every temporal scalar series in an .rrd: {entity path: (stamps_ns int64, values float)},
    sorted by stamp. For tests and for checking a demo's recording."""
    import pyarrow as pa
    import pyarrow.compute as pc

    out: dict[str, tuple[list, list]] = {}
    reader = rr.chunk.RrdReader(str(path))
    for chunk in reader.stream():
        if chunk.is_static or TIMELINE not in chunk.timeline_names:
            continue
        batch = chunk.to_record_batch()
        if "Scalars:scalars" not in batch.schema.names:
            continue
        t = batch.column(TIMELINE).cast(pa.int64()).to_numpy(zero_copy_only=False)
        col = batch.column("Scalars:scalars")
        vals = pc.list_flatten(col).to_numpy(zero_copy_only=False).astype(float)
        if len(vals) != len(t):    # one scalar per row is what this sink writes
            raise RerunSinkError(f"{chunk.entity_path}: {len(vals)} scalars for {len(t)} rows")
        ts, vs = out.setdefault(chunk.entity_path, ([], []))
        ts.append(t)
        vs.append(vals)
    result = {}
    for ent, (ts, vs) in out.items():
        t, v = np.concatenate(ts), np.concatenate(vs)
        order = np.argsort(t, kind="stable")
        result[ent] = (t[order], v[order])
    return result


def read_entities(path) -> dict[str, dict]:
    """{entity path: {"static": bool, "rows": int, "components": set}} of an .rrd's recording."""
    out: dict[str, dict] = {}
    for chunk in rr.chunk.RrdReader(str(path)).stream():
        e = out.setdefault(chunk.entity_path, {"static": False, "rows": 0, "components": set()})
        e["static"] |= chunk.is_static
        if not chunk.is_static:
            e["rows"] += chunk.num_rows
        e["components"] |= {n for n in chunk.to_record_batch().schema.names
                            if ":" in n and not n.startswith("rerun.")}
    return out


def has_blueprint(path) -> bool:
    """True when the .rrd carries a blueprint for its application."""
    return bool(rr.chunk.RrdReader(str(path)).blueprints())


def blueprint_views(path) -> set[tuple[str, str, str]]:
    """{(view class, origin, name)} of every view in the .rrd's blueprints (the sink sends its
    blueprint as the default and again when a joint-state prefix appears)."""
    reader = rr.chunk.RrdReader(str(path))
    views: dict[str, dict] = {}
    for store in reader.blueprints():
        for chunk in reader.stream(store=store):
            if not chunk.entity_path.startswith("/view/"):
                continue
            batch = chunk.to_record_batch()
            v = views.setdefault(f"{store.recording_id}{chunk.entity_path}", {})
            for key, col in (("class", "ViewBlueprint:class_identifier"),
                             ("origin", "ViewBlueprint:space_origin"), ("name", "ViewBlueprint:display_name")):
                if col in batch.schema.names:
                    vals = [x for x in batch.column(col).to_pylist() if x]
                    if vals:
                        v[key] = vals[-1][0] if isinstance(vals[-1], list) else vals[-1]
    return {(v["class"], v.get("origin", ""), v.get("name", "")) for v in views.values() if v.get("class")}


__all__ = ["RerunSink", "RerunSinkError", "parse_target", "make_blueprint", "read_scalars",
           "read_entities", "has_blueprint", "blueprint_views", "disable_telemetry", "PARTS", "TIMELINE", "DEFAULT_URL"]
