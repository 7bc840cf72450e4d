"""Live plots of the split joint forces in Rerun (rerun-sdk 0.41, pinned). This module and its two
parts, ``rerun_layout`` (entity names, styling, the blueprint) and ``rerun_columns`` (checks,
buffers, the columns sent), are the only ones that import rerun, so an API change between Rerun
releases touches nothing else.

    sink = RerunSink("save:out/run.rrd", model.joint_names, model=model, max_rate_hz=100)
    sink.log_split(stamp_ns, split, error_pct)       # split: .inertial .coriolis .gravity .total
    sink.log_joint_state(stamp_ns, q, qd, effort)    # and the arm's pose in 3D when model is given
    sink.log_sample(stamp_ns, inertial, coriolis, gravity, total, error_pct, q, qd)  # a node's fast path
    sink.log_batch(stamps_ns, split_batch, error_pct_batch)   # offline data, sent as columns
    sink.status, sink.counts                        # for diagnostics
    sink.close()

Entity tree (one timeline, ``stamp``, the ROS message stamps):
    torque/<joint>/{inertial,coriolis,gravity,total}   the three parts of eq. (2) and their sum
    error/<joint>                                      |(f2 − f1)/f2|·100 of §4.2, %, per sample
    error_rms/<joint>                                  100·RMS(f2 − f1)/RMS(f2) over the last rms_window_s
    tolerance                                          the 5 % line drawn on both error plots
    <prefix>/<joint>/{q,qd,effort}                     a joint state (prefix "sim" by default)
    arm/<link>                                         link frames H_l = A_1…A_l (report §2)
    arm/skeleton                                       a line through the joint origins

The caller's thread only checks and queues: ``log_sample`` (what the node uses) appends its lists
to a queue and nothing else; a background thread validates, decimates nothing further, computes the
windowed RMS, buffers, and sends columns (``send_columns``) every FLUSH_PERIOD_S (or at FLUSH_ROWS
samples). ``max_rate_hz`` decimates by stamp before anything is queued. A live sink (spawn,
connect) checks its viewer every HEALTH_PERIOD_S: a viewer that went away is reported in
``status`` ("lost: ...", samples dropped and counted), and when one listens at the URL again the
sink reconnects and re-sends its recording name, static styling and blueprint (``RecordingTarget``
here: the file or the viewer).
"""
from __future__ import annotations

import collections
import ipaddress
import os
import re
import shutil
import socket
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np

from ..dynamics.errors import LedynError

# Usage data. Importing this module changes nothing in the process environment. rerun-sdk 0.41 sends
# nothing from this process by default: its OpenTelemetry export runs only when TELEMETRY_ENABLED=true
# and an OTLP endpoint are set (rerun/_tracing.py), which is the user's to decide for their process.
# The viewer (the rerun_cli binary) records usage analytics unless the user opted out with Rerun's
# documented switch, `rerun analytics disable` (a per-user config file), or it runs with CI set
# (re_analytics; FORCE_RERUN_ANALYTICS overrides that). A viewer this package starts (spawn_viewer,
# the screenshots) gets viewer_env(): those switches in the child's environment only.
VIEWER_ENV = {"TELEMETRY_ENABLED": "false", "CI": "1", "RERUN_APP_ONLY": "true"}
VIEWER_ENV_UNSET = ("FORCE_RERUN_ANALYTICS", "RERUN_TELEMETRY_ENDPOINT", "OTEL_EXPORTER_OTLP_ENDPOINT",
                    "OTEL_EXPORTER_OTLP_TRACES_ENDPOINT")


def viewer_env(environ=None) -> dict[str, str]:
    """A copy of ``environ`` (default: this process's) for a Rerun viewer process this package
    starts, with its usage reporting switched off. ``os.environ`` itself is never changed."""
    env = {k: v for k, v in (os.environ if environ is None else environ).items() if k not in VIEWER_ENV_UNSET}
    env.update(VIEWER_ENV)
    return env



import rerun as rr  # noqa: E402,F401  (the sink's recording stream; the layout and the columns use it too)

from .rerun_columns import (POSE_PERIOD_S, ColumnWriter, RerunSinkError, check_errors,  # noqa: E402,F401
                            check_prefix, check_split, check_stamp, check_vector)
from .rerun_layout import (ERROR_RANGE, JOINT_COLORS, PART_COLORS, PART_WIDTHS, PARTS,  # noqa: E402,F401
                           RMS_WINDOW_S, STATE_COLORS, STATE_FIELDS, TIMELINE, TOLERANCE_COLOR, TOLERANCE_PCT,
                           SinkLayout, blueprint_tab_names, entity_part, make_blueprint)

RERUN_VERSION = "0.41.0"
DEFAULT_PORT = 9876
DEFAULT_URL = f"rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy"
SPAWN_PORT = DEFAULT_PORT
URL_SCHEMES = ("rerun", "rerun+http", "rerun+https")
ALLOW_REMOTE_ENV = "LEDYN_RERUN_ALLOW_REMOTE"   # "1": allow a connect:<url> to a non-loopback host
LIVE_WINDOW_S = 10.0            # a live viewer shows the last this many seconds (files: everything)
FLUSH_PERIOD_S = 0.1            # s between two sends of the buffered samples (live plots lag this much)
FLUSH_ROWS = 500                # or sooner, when this many samples are waiting
CLOSE_TIMEOUT_S = 2.0           # close() waits this long for a viewer to take what is left
HEALTH_PERIOD_S = 1.0           # a live sink asks its viewer to acknowledge what it got this often
HEALTH_TIMEOUT_S = 2.0          # ... and counts it lost when that fails or takes longer
RECONNECT_PERIOD_S = 1.0        # a lost viewer's URL is probed this often
QUEUE_LIMIT = 100_000           # samples waiting for the sender beyond this are dropped (counted)


# ----------------------------------------------------------------------------------- targets

def _is_loopback(host: str) -> bool:
    if host in ("localhost", "localhost.localdomain"):
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


_TARGET_FORMS = "'spawn', 'connect', 'connect:<port>', 'connect:<url>' or 'save:<path.rrd>'"
_HOST_PORT = re.compile(r"(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9.-]+):(\d+)")


def _port(text: str, url: str) -> int:
    port = int(text)
    if not 0 < port < 65536:
        raise RerunSinkError(f"bad port in {url!r}", field="target")
    return port


def connect_url(rest: str) -> tuple[str, str | None]:
    """The viewer URL of ``connect:<rest>`` and a note when it was rewritten. Like the viewer's own
    ``--connect``: empty is the default URL, a bare port is ``rerun+http://127.0.0.1:<port>/proxy``;
    also ``host:port``, and a URL whose path is ``/proxy`` (or none). ``rerun://`` is gRPC over TLS
    (what ``rerun+https://`` means): a viewer on loopback never serves TLS, so there it becomes
    ``rerun+http://`` and the note says so; a remote ``rerun://`` stays as it is."""
    rest = rest.strip()
    if not rest:
        return DEFAULT_URL, None
    if rest.isdigit():
        return f"rerun+http://127.0.0.1:{_port(rest, rest)}/proxy", None
    m = _HOST_PORT.fullmatch(rest)
    if m:
        url = f"rerun+http://{m.group(1)}:{_port(m.group(2), rest)}/proxy"
    else:
        url = rest
    parts = urlsplit(url)
    if parts.scheme not in URL_SCHEMES or not parts.hostname:
        raise RerunSinkError(f"URL must look like {DEFAULT_URL} (scheme one of {URL_SCHEMES}) or be a "
                             f"port, got {rest!r}", field="target")
    try:
        parts.port  # noqa: B018  (raises on a bad port)
    except ValueError:
        raise RerunSinkError(f"bad port in {rest!r}", field="target") from None
    if parts.path not in ("", "/", "/proxy") or parts.query or parts.fragment:
        raise RerunSinkError(f"the URL's path must be /proxy, got {rest!r}", field="target")
    note = None
    scheme = parts.scheme
    if scheme == "rerun" and _is_loopback(parts.hostname):
        scheme = "rerun+http"
        note = (f"{rest!r}: rerun:// is gRPC over TLS, which a viewer on this machine does not serve; "
                f"using rerun+http://{parts.netloc}/proxy")
    url = f"{scheme}://{parts.netloc}/proxy"
    if not _is_loopback(parts.hostname) and os.environ.get(ALLOW_REMOTE_ENV) != "1":
        raise RerunSinkError(f"host {parts.hostname!r} is not loopback; only 127.0.0.1/::1/"
                             f"localhost are allowed unless {ALLOW_REMOTE_ENV}=1", field="target")
    return url, note


def parse_target(target: str) -> tuple[str, str | None]:
    """("spawn", None), ("connect", url) or ("save", path) from a target string; RerunSinkError
    if it is none of ``spawn``, ``connect``, ``connect:<port>``, ``connect:<url>``, ``save:<path.rrd>``
    (``connect_url`` says which URLs, and which are rewritten)."""
    if not isinstance(target, str) or not target.strip():
        raise RerunSinkError(f"must be {_TARGET_FORMS}, got {target!r}", field="target")
    target = target.strip()
    kind, _, rest = target.partition(":")
    if kind == "spawn" and not rest:
        return "spawn", None
    if kind == "connect":
        return "connect", connect_url(rest)[0]
    if kind == "save":
        path = rest.strip()
        if not path:
            raise RerunSinkError("'save:' needs a path, e.g. save:out/run.rrd", field="target")
        if not path.endswith(".rrd"):
            raise RerunSinkError(f"the recording file must end in .rrd, got {path!r}", field="target")
        return "save", path
    raise RerunSinkError(f"must be {_TARGET_FORMS}, got {target!r}", field="target")


def _listening(url: str, timeout_s: float) -> OSError | None:
    """None when something accepts TCP connections at ``url``'s host and port, else the error."""
    parts = urlsplit(url)
    port = parts.port or (443 if parts.scheme in ("rerun", "rerun+https") else DEFAULT_PORT)
    try:
        with socket.create_connection((parts.hostname, port), timeout=timeout_s):
            return None
    except OSError as e:
        return e


def _probe_viewer(url: str, timeout_s: float = 1.0) -> None:
    """Fail now, clearly, when nothing listens at ``url`` (else Rerun retries in the background
    and a later close() waits seconds for a viewer that never comes)."""
    e = _listening(url, timeout_s)
    if e is not None:
        raise RerunSinkError(f"no Rerun viewer listens at {url} ({e.strerror or e}); start one "
                             f"(`rerun`, or `rerun --serve-grpc` for one that viewers join and "
                             f"leave) or use 'save:<path.rrd>'", field="target")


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


def viewer_executable() -> str | None:
    """The viewer binary shipped in the rerun-sdk wheel (so spawning works without PATH)."""
    try:
        import rerun_cli
    except ImportError:
        return None
    exe = Path(rerun_cli.__file__).with_name("rerun")
    return str(exe) if exe.is_file() and os.access(exe, os.X_OK) else None


def spawn_viewer(port: int, executable: str) -> subprocess.Popen:
    """Start the Rerun viewer ``executable`` serving gRPC on 127.0.0.1:``port`` in a session of its own
    (it outlives this process, as a viewer opened by hand would), its environment ``viewer_env()``."""
    cmd = [executable, f"--port={port}", "--bind=127.0.0.1", "--memory-limit=75%",
           "--server-memory-limit=1GiB", "--expect-data-soon", "--hide-welcome-screen"]
    return subprocess.Popen(cmd, env=viewer_env(), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            start_new_session=True)


# ----------------------------------------------------------------------------------- the recording

class RecordingTarget:
    """Where one sink's recording stream goes, and the plumbing of it: the ``.rrd`` file of
    ``save:``, the viewer of ``connect:`` (probed first), the viewer ``spawn`` starts (and waits
    for); for a live one, whether its viewer still takes data (``mind``: a health check every
    HEALTH_PERIOD_S, a lost viewer's URL probed every RECONNECT_PERIOD_S and reconnected to).
    ``finish`` flushes and disconnects, never waiting long for a viewer that is gone."""

    def __init__(self, target: str, rec):
        self.kind, self.where = parse_target(target)
        self.note = connect_url(target.strip().partition(":")[2])[1] if self.kind == "connect" else None
        self.rec = rec
        self.live = self.kind != "save"
        self.path = Path(self.where) if self.kind == "save" else None
        self.viewer: subprocess.Popen | None = None     # the viewer process of a "spawn" target
        self.url = self.where if self.kind == "connect" else (
            f"rerun+http://127.0.0.1:{SPAWN_PORT}/proxy" if self.kind == "spawn" else None)
        self.lost_since: float | None = None   # monotonic time the viewer went away
        self.lost_reason: str | None = None
        self._next_health = self._next_reconnect = 0.0

    def open(self, blueprint) -> None:
        """Open the file or the connection, with ``blueprint`` as the default layout."""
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
            _probe_viewer(self.url)
            try:
                self.rec.connect_grpc(self.url, default_blueprint=blueprint)
            except (RuntimeError, ValueError) as e:
                raise RerunSinkError(f"cannot connect to {self.url}: {e}", field="target") from None
        else:
            self._spawn()
            self.rec.connect_grpc(self.url, default_blueprint=blueprint)

    def _spawn(self) -> None:
        problem = display_problem()
        if problem:
            raise RerunSinkError(f"'spawn' needs a display: {problem}. Use 'save:<path.rrd>' and "
                                 "open the file later, or 'connect' to a viewer started elsewhere.",
                                 field="target")
        exe = viewer_executable() or shutil.which("rerun")
        self.url = f"rerun+http://127.0.0.1:{SPAWN_PORT}/proxy"
        if exe is None:
            raise RerunSinkError("no Rerun viewer executable (rerun-sdk's rerun_cli/rerun, or rerun on "
                                 "PATH); use 'save:<path.rrd>'", field="target")
        try:
            self.viewer = spawn_viewer(SPAWN_PORT, exe)
        except OSError as e:
            raise RerunSinkError(f"cannot spawn the viewer {exe}: {e}", field="target") from None
        deadline = time.monotonic() + 10.0
        while _listening(self.url, 0.5) is not None:
            code = self.viewer.poll()
            if code is not None or time.monotonic() > deadline:
                why = f"exited with status {code}" if code is not None else f"does not listen at {self.url}"
                raise RerunSinkError(f"the spawned viewer ({exe}) {why} (it could not open a window?); use "
                                     "'save:<path.rrd>'", field="target")
            time.sleep(0.1)

    def mind(self, blueprint, on_reconnect) -> bool:
        """A live target's health check, or a reconnect attempt while lost (``blueprint()`` the
        default layout then, ``on_reconnect()`` re-sends the setup). True when it reconnected."""
        now = time.monotonic()
        if self.lost_since is None:
            if now < self._next_health:
                return False
            self._next_health = now + HEALTH_PERIOD_S
            try:
                self.rec.flush(timeout_sec=HEALTH_TIMEOUT_S)
            except RuntimeError as e:
                self.lost_since, self.lost_reason = now, str(e).split(", uri:")[0]
                self._next_reconnect = now
            return False
        if now < self._next_reconnect:
            return False
        self._next_reconnect = now + RECONNECT_PERIOD_S
        if _listening(self.url, 0.2) is not None:
            return False
        self.rec.connect_grpc(self.url, default_blueprint=blueprint())
        on_reconnect()
        self.lost_since = self.lost_reason = None
        self._next_health = now + HEALTH_PERIOD_S
        return True

    def finish(self) -> str | None:
        """Flush and disconnect; the error when a viewer did not take what was left (dropped)."""
        try:
            self.rec.flush(timeout_sec=CLOSE_TIMEOUT_S)
        except RuntimeError as e:
            # no viewer at the URL: what is buffered is dropped; don't wait Rerun's 5 s for it
            threading.Thread(target=self.rec.disconnect, name="rerun-disconnect", daemon=True).start()
            return str(e)
        self.rec.disconnect()
        return None


# ----------------------------------------------------------------------------------- the sink

def _check_arguments(names, joint_names, app_id, recording_name, recording_id, model, numbers: dict):
    if not names or not all(isinstance(j, str) and j for j in names):
        raise RerunSinkError(f"must be a non-empty list of names, got {joint_names!r}", field="joint_names")
    if len(set(names)) != len(names):
        raise RerunSinkError(f"has duplicates: {names}", field="joint_names")
    if not isinstance(app_id, str) or not app_id:
        raise RerunSinkError(f"must be a non-empty string, got {app_id!r}", field="app_id")
    for fld, value in (("recording_name", recording_name), ("recording_id", recording_id)):
        if value is not None and not (isinstance(value, str) and value.strip()):
            raise RerunSinkError(f"must be a non-empty string or None, got {value!r}", field=fld)
    if model is not None and not (hasattr(model, "joint_names") and hasattr(model, "links")):
        raise RerunSinkError(f"must be a RobotModel (load_model), got {type(model).__name__}", field="model")
    if model is not None and list(model.joint_names) != names:
        raise RerunSinkError(f"model joints {list(model.joint_names)} differ from {names}", field="model")
    for fld, value in numbers.items():
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) \
                or value < 0 or (fld == "rms_window_s" and value == 0):
            raise RerunSinkError(f"must be a finite number ≥ 0{' (> 0)' if fld == 'rms_window_s' else ''}, "
                                 f"got {value!r}", field=fld)


class RerunSink:
    """Stream the split joint forces (and joint states, and the pose) of one arm to Rerun.

    target: "spawn" (start the viewer shipped with rerun-sdk; needs a display), "connect" (a viewer
    at the default URL on 127.0.0.1), "connect:<port>", "connect:<url>" (loopback only unless
    LEDYN_RERUN_ALLOW_REMOTE=1) or "save:<path.rrd>". model (optional, a RobotModel with these
    joints) adds the 3D pose and the units; ``prismatic`` gives the units without a model.
    recording_name names the recording in the viewer; recording_id (any string) makes two sinks,
    e.g. the sim's and the node's, write one recording. max_rate_hz > 0 logs at most that many
    samples per second of stamp time (per stream); window_s: the plots show the last this many
    seconds (default: LIVE_WINDOW_S live, everything in a file); markers: draw each sample as a
    point too (sparse data such as a sweep). One caller thread at a time.

    Its parts: ``RecordingTarget`` (the file or the viewer), ``SinkLayout`` (the styling and the
    blueprint, ``rerun_layout``), ``ColumnWriter`` (the checked, buffered columns, ``rerun_columns``);
    this class is the caller's API, the queue and the sender thread.
    """

    def __init__(self, target: str, joint_names, app_id: str = "ledyn_ros",
                 recording_name: str | None = None, *, model=None, recording_id: str | None = None,
                 max_rate_hz: float = 0.0, window_s: float | None = None, markers: bool = False,
                 prismatic=None, rms_window_s: float = RMS_WINDOW_S, show_prefixes=()):
        parse_target(target)                            # a bad target is named before anything else
        names = list(joint_names) if isinstance(joint_names, (list, tuple)) else None
        _check_arguments(names, joint_names, app_id, recording_name, recording_id, model,
                         {"max_rate_hz": max_rate_hz, "rms_window_s": rms_window_s,
                          "window_s": 0.0 if window_s is None else window_s})
        if prismatic is None:
            prismatic = list(model.prismatic) if model is not None else [False] * len(names)
        prismatic = [bool(p) for p in prismatic]
        if len(prismatic) != len(names):
            raise RerunSinkError(f"needs one flag per joint ({len(names)}), got {len(prismatic)}",
                                 field="prismatic")
        shown = [check_prefix(p) for p in show_prefixes]     # tabs laid out before their data comes
        self.joint_names = names
        self.n = len(names)
        self.model = model
        self.prismatic = prismatic
        self.rms_window_s = float(rms_window_s)
        self.markers = bool(markers)
        self.app_id = app_id
        self.recording_id = recording_id or str(uuid.uuid4())
        self.recording_name = recording_name or f"{app_id} {time.strftime('%Y-%m-%d %H:%M:%S')}"
        self._period_ns = int(round(1e9 / max_rate_hz)) if max_rate_hz else 0
        self._last_kept: dict[str, int] = {}
        self._queue: collections.deque = collections.deque()
        # caller-side counts (its thread only) and sender-side counts (the sender's only)
        self.counts = {"queued": 0, "decimated": 0, "overflow": 0, "rejected": 0, "dropped": 0, "reconnects": 0}
        self.error: str | None = None          # set when the background sender failed for good
        self.close_error: str | None = None
        self._closed = False

        self.rec = rr.RecordingStream(app_id, recording_id=self.recording_id, send_properties=True)
        # Only the message stamps are time here: no wall-clock or tick timelines.
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        self.target = RecordingTarget(target, self.rec)
        self.window_s = (LIVE_WINDOW_S if self.live else None) if window_s is None else (window_s or None)
        self.layout = SinkLayout(self.rec, names, prismatic, with_pose=model is not None,
                                 links=[entity_part(l.name) for l in model.links] if model is not None else [],
                                 window_s=self.window_s, rms_window_s=self.rms_window_s, markers=self.markers,
                                 shown=shown)
        self.columns = ColumnWriter(self.layout, self.n, self.counts, model=model, rms_window_s=self.rms_window_s)
        self.target.open(self.layout.blueprint())
        self.layout.send_setup(self.recording_name)
        self._start_sender()

    # ---- what the target, the layout and the writer hold
    kind = property(lambda self: self.target.kind)
    where = property(lambda self: self.target.where)
    note = property(lambda self: self.target.note)
    live = property(lambda self: self.target.live)
    path = property(lambda self: self.target.path)
    url = property(lambda self: self.target.url)
    viewer = property(lambda self: self.target.viewer)
    last_rejection = property(lambda self: self.columns.last_rejection)
    _split_buf = property(lambda self: self.columns.split_buf)
    _blueprint_split = property(lambda self: self.layout.blueprint_split)

    def blueprint(self, active_tab: int | None = None):
        """The layout of what this sink has logged so far, with tab ``active_tab`` shown."""
        return self.layout.blueprint(active_tab)

    def tabs(self) -> list[str]:
        """The names of the tabs of ``blueprint()``, in order."""
        return self.layout.tabs()

    # ---- logging (the caller's thread: checks, decimation, a queue append)
    def _check_open(self):
        if self._closed:
            raise RerunSinkError("is closed")
        if self.error is not None:
            raise RerunSinkError(f"streaming failed: {self.error}")

    def _keep(self, stream: str, t: int) -> bool:
        """Decimation by stamp: False when ``stream`` kept a sample less than 1/max_rate_hz ago."""
        if not self._period_ns:
            return True
        last = self._last_kept.get(stream)
        if last is not None and last <= t < last + self._period_ns:
            self.counts["decimated"] += 1
            return False
        self._last_kept[stream] = t
        return True

    def _enqueue(self, item) -> None:
        if len(self._queue) >= QUEUE_LIMIT:
            self.counts["overflow"] += 1      # the sender is stuck: never grow without bound
            return
        self._queue.append(item)
        self.counts["queued"] += 1
        if len(self._queue) >= FLUSH_ROWS:
            self._wake.set()

    def log_split(self, stamp_ns: int, split, error_pct=None) -> bool:
        """One computed sample: the four parts per joint (and the §4.2 error, when given). Checked
        here (RerunSinkError naming the field); False when decimated."""
        self._check_open()
        t = check_stamp(stamp_ns, "stamp_ns")
        parts = check_split(split, self.n, None, "split")
        err = check_errors(error_pct, self.n, None, "error_pct")
        if not self._keep("", t):
            return False
        self._enqueue(("split", t, parts, err))
        return True

    def log_joint_state(self, stamp_ns: int, q, qd, effort=None, prefix: str = "sim") -> bool:
        """A joint state under ``<prefix>/<joint>/{q,qd,effort}``; with a model also the pose."""
        self._check_open()
        t = check_stamp(stamp_ns, "stamp_ns")
        prefix = check_prefix(prefix)
        q = check_vector(q, self.n, "q")
        qd = check_vector(qd, self.n, "qd")
        eff = None if effort is None else check_vector(effort, self.n, "effort")
        if not self._keep(prefix, t):
            return False
        self._enqueue(("state", t, prefix, q, qd, eff))
        return True

    def log_sample(self, stamp_ns: int, inertial, coriolis, gravity, total, error_pct, q, qd,
                   prefix: str = "state") -> bool:
        """A node's sample in one call, as plain sequences: the split (and its error) and the state
        it belongs to. Costs the caller a decimation check and a queue append; the sender thread
        checks it (a bad sample is counted in counts["rejected"], last_rejection says why)."""
        self._check_open()
        if not self._keep("", stamp_ns):
            return False
        self._enqueue(("sample", stamp_ns, inertial, coriolis, gravity, total, error_pct, q, qd, prefix))
        return True

    def log_batch(self, stamps_ns, split_batch, error_pct_batch=None) -> None:
        """Offline data: N samples at once (split parts (N, n)), sent as columns (not decimated)."""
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
        parts = check_split(split_batch, self.n, N, "split_batch")
        err = check_errors(error_pct_batch, self.n, N, "error_pct_batch")
        self.flush()
        with self._send_lock:
            self.layout.note_split()
            self.columns.send_split(stamps.astype(np.int64), parts, None if error_pct_batch is None else err)

    # ---- the sender thread: checks queued samples, buffers them, sends columns, minds the viewer
    def _start_sender(self):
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
                if self.live and self.target.mind(self.layout.blueprint,
                                                  lambda: self.layout.send_setup(self.recording_name)):
                    self.counts["reconnects"] += 1
            except Exception as e:  # noqa: BLE001 - broad on purpose: the sender thread's end, whatever rerun's
                # Rust layer raised; it must be reported (status, error), not end the thread unseen
                self.error = f"{type(e).__name__}: {e}"
                return

    def flush(self) -> None:
        """Check and send every queued sample now (the background thread does this on its own)."""
        with self._send_lock:
            queue = self._queue
            while queue:
                self.columns.take(queue.popleft())
            if self.target.lost_since is not None:      # nobody to send to: count, keep the RMS window going
                self.columns.drop()
            else:
                self.columns.send()

    @property
    def lost(self) -> bool:
        """True while a live sink's viewer is gone (samples are dropped until it reconnects)."""
        return self.target.lost_since is not None

    @property
    def status(self) -> str:
        """One line for diagnostics: where it streams, or why it does not."""
        if self.error is not None:
            return f"error: {self.error}"
        if self._closed:
            return "closed"
        c = self.counts
        tail = f"; {c['decimated']} decimated" if c["decimated"] else ""
        tail += f", {c['overflow']} over the queue limit" if c["overflow"] else ""
        tail += f", {c['rejected']} rejected ({self.last_rejection})" if c["rejected"] else ""
        if self.target.lost_since is not None:
            return (f"lost: no viewer at {self.url} for {time.monotonic() - self.target.lost_since:.0f} s "
                    f"({self.target.lost_reason}); reconnecting, {c['dropped']} samples dropped{tail}")
        if self.kind == "save":
            return f"saving to {self.path}{tail}"
        return f"streaming to {self.url}" + (f", {c['reconnects']} reconnect(s)" if c["reconnects"] else "") + tail

    def close(self) -> None:
        """Send what is queued, finish the file (or the connection). Idempotent; never raises."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._wake.set()
        self._thread.join(timeout=CLOSE_TIMEOUT_S)
        try:
            self.flush()
        except Exception as e:  # noqa: BLE001 - broad on purpose: close() never raises (it runs in shutdown
            # paths), whatever rerun's Rust layer raised; what it lost is in close_error
            self.close_error = f"{type(e).__name__}: {e}"
        error = self.target.finish()
        if error is not None:
            self.close_error = error

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


__all__ = ["RerunSink", "RerunSinkError", "parse_target", "connect_url", "make_blueprint", "blueprint_tab_names",
           "viewer_env", "spawn_viewer", "viewer_executable", "PARTS", "TIMELINE", "DEFAULT_URL", "TOLERANCE_PCT"]
