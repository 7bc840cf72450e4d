"""Live plots of the split joint forces in Rerun (rerun-sdk 0.41, pinned): the one module that
imports rerun, so an API change between Rerun releases touches nothing else.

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
sink reconnects and re-sends its recording name, static styling and blueprint.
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


import rerun as rr  # noqa: E402
import rerun.blueprint as rrb  # noqa: E402

RERUN_VERSION = "0.41.0"
DEFAULT_PORT = 9876
DEFAULT_URL = f"rerun+http://127.0.0.1:{DEFAULT_PORT}/proxy"
SPAWN_PORT = DEFAULT_PORT
URL_SCHEMES = ("rerun", "rerun+http", "rerun+https")
ALLOW_REMOTE_ENV = "LEDYN_RERUN_ALLOW_REMOTE"   # "1": allow a connect:<url> to a non-loopback host
TIMELINE = "stamp"
PARTS = ("inertial", "coriolis", "gravity", "total")
# on the viewer's dark background (13, 13, 13): the total light, the parts in three clear hues
PART_COLORS = {"inertial": (80, 160, 255), "coriolis": (255, 90, 80), "gravity": (90, 200, 90),
               "total": (235, 235, 235)}
PART_WIDTHS = {"inertial": 1.5, "coriolis": 1.5, "gravity": 1.5, "total": 2.5}
STATE_FIELDS = ("q", "qd", "effort")
STATE_COLORS = {"q": (80, 160, 255), "qd": (255, 160, 40), "effort": (190, 130, 255)}
# one colour per joint on the error plots (cycled past ten joints)
JOINT_COLORS = ((80, 160, 255), (255, 160, 40), (90, 200, 90), (255, 90, 80), (190, 130, 255),
                (200, 140, 100), (255, 130, 210), (170, 170, 170), (220, 220, 60), (60, 220, 230))
TOLERANCE_PCT = 5.0             # the report's tolerance on the Coriolis error (the tables' limit speeds)
TOLERANCE_COLOR = (200, 200, 200)
ERROR_RANGE = (0.0, 100.0)      # % shown on the error plots (|C/F| spikes to 1e5 % at F's zero crossings)
RMS_WINDOW_S = 1.0              # window of the RMS(C)/RMS(F) ratio, s of stamp time
LIVE_WINDOW_S = 10.0            # a live viewer shows the last this many seconds (files: everything)
FLUSH_PERIOD_S = 0.1            # s between two sends of the buffered samples (live plots lag this much)
FLUSH_ROWS = 500                # or sooner, when this many samples are waiting
CLOSE_TIMEOUT_S = 2.0           # close() waits this long for a viewer to take what is left
POSE_PERIOD_S = 1.0 / 30.0      # the 3D pose is logged at most this often in stamp time
HEALTH_PERIOD_S = 1.0           # a live sink asks its viewer to acknowledge what it got this often
HEALTH_TIMEOUT_S = 2.0          # ... and counts it lost when that fails or takes longer
RECONNECT_PERIOD_S = 1.0        # a lost viewer's URL is probed this often
QUEUE_LIMIT = 100_000           # samples waiting for the sender beyond this are dropped (counted)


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


def _entity_part(name: str) -> str:
    return rr.escape_entity_path_part(name)


def _units(prismatic) -> list[dict[str, str]]:
    """Per joint: the units of its force, position and velocity (N, m, m/s for a prismatic joint)."""
    return [{"force": "N", "q": "m", "qd": "m/s"} if p else {"force": "N·m", "q": "rad", "qd": "rad/s"}
            for p in prismatic]


def _prefix_title(prefix: str) -> str:
    return "joint state" if prefix == "state" else f"{prefix} joint state"


# ----------------------------------------------------------------------------------- blueprint

def make_blueprint(joint_names, state_prefixes=(), with_pose: bool = False, with_split: bool = True, *,
                   prismatic=None, effort_prefixes=(), window_s: float | None = None,
                   rms_window_s: float = RMS_WINDOW_S, active_tab: int | None = None) -> rrb.Blueprint:
    """Tabs: the force parts (one plot per joint, in its units), the Coriolis error (per sample and
    windowed RMS, fixed 0–100 % with the tolerance line), a tab per joint-state prefix (q and q̇ on
    one plot, the effort of prefixes in ``effort_prefixes`` on its own), and with a model the arm in
    3D. ``window_s``: the plots show the last this many seconds (live); None: everything."""
    units = _units(prismatic if prismatic is not None else [False] * len(joint_names))
    joints = [_entity_part(j) for j in joint_names]
    window = None
    if window_s:
        window = rrb.VisibleTimeRange(TIMELINE, start=rrb.TimeRangeBoundary.cursor_relative(seconds=-window_s),
                                      end=rrb.TimeRangeBoundary.cursor_relative())

    def plot(**kw):
        return rrb.TimeSeriesView(time_ranges=window, **kw)

    def error_plot(origin, name):
        return plot(origin=origin, contents=["+ $origin/**", "+ /tolerance"], name=name,
                    axis_y=rrb.ScalarAxis(range=ERROR_RANGE, zoom_lock=False))
    tabs = []
    if with_split:
        tabs.append(rrb.Grid(*[plot(origin=f"torque/{j}", name=f"{name}: force parts, {u['force']}")
                               for j, name, u in zip(joints, joint_names, units)], name="force parts"))
        tabs.append(rrb.Vertical(
            error_plot("error", f"Coriolis/centripetal error |C/F|·100 per sample, % (report §4.2; "
                                f"{TOLERANCE_PCT:g} % line)"),
            error_plot("error_rms", f"windowed error 100·RMS(C)/RMS(F) over {rms_window_s:g} s, %"),
            name="Coriolis error"))
    for prefix in state_prefixes:
        cells = []
        for j, name, u in zip(joints, joint_names, units):
            motion = plot(origin=f"{prefix}/{j}", contents=["+ $origin/q", "+ $origin/qd"],
                          name=f"{name}: q, {u['q']}; q̇, {u['qd']}")
            if prefix in effort_prefixes:
                cells.append(rrb.Vertical(motion, plot(origin=f"{prefix}/{j}", contents=["+ $origin/effort"],
                                                       name=f"{name}: effort, {u['force']}")))
            else:
                cells.append(motion)
        tabs.append(rrb.Grid(*cells, name=_prefix_title(prefix)))
    if with_pose:
        tabs.append(rrb.Spatial3DView(origin="arm", name="arm in 3D"))
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=active_tab), collapse_panels=True)


def blueprint_tab_names(joint_names, state_prefixes=(), with_pose: bool = False, with_split: bool = True):
    """The tab names of ``make_blueprint``, in order (for a screenshot of each)."""
    names = ["force parts", "Coriolis error"] if with_split else []
    names += [_prefix_title(p) for p in state_prefixes]
    return names + (["arm in 3D"] if with_pose else [])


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


def _errors(error_pct, n: int, batch: int | None, field: str) -> np.ndarray:
    if error_pct is None:
        return np.full((n,) if batch is None else (batch, n), np.nan)
    e = _vector(error_pct, n, field, finite=False, batch=batch)
    if np.any(np.isnan(e)) or np.any(e < 0):
        raise RerunSinkError("must be ≥ 0 (NaN is not an error value)", field=field)
    # +inf (f2 = 0 with a Coriolis part) has no place on a plot: leave a gap there
    return np.where(np.isfinite(e), e, np.nan)


def _prefix(prefix) -> str:
    if not isinstance(prefix, str) or not prefix or prefix.strip("/") in ("torque", "error", "error_rms",
                                                                          "tolerance", "arm"):
        raise RerunSinkError(f"must be a non-empty name other than torque/error/error_rms/tolerance/arm, "
                             f"got {prefix!r}", field="prefix")
    return "/".join(_entity_part(p) for p in prefix.strip("/").split("/") if p)


class _Parts:
    """The four parts of one sample, as ``_split_parts`` reads them."""
    __slots__ = PARTS

    def __init__(self, inertial, coriolis, gravity, total):
        self.inertial, self.coriolis, self.gravity, self.total = inertial, coriolis, gravity, total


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


class _WindowedRms:
    """100·RMS(C)/RMS(F) per joint over the samples of the last ``window_ns`` of stamp time, kept
    across batches (a stamp going backwards starts the window again)."""

    def __init__(self, window_ns: int, n: int):
        self.window_ns = window_ns
        self.t = np.zeros(0, dtype=np.int64)
        self.c2 = np.zeros((0, n))
        self.f2 = np.zeros((0, n))

    def __call__(self, stamps: np.ndarray, coriolis: np.ndarray, total: np.ndarray) -> np.ndarray:
        if self.t.size and stamps.size and stamps[0] < self.t[-1]:
            self.t, self.c2, self.f2 = self.t[:0], self.c2[:0], self.f2[:0]
        t = np.concatenate([self.t, stamps])
        c2 = np.concatenate([self.c2, coriolis ** 2])
        f2 = np.concatenate([self.f2, total ** 2])
        if np.any(np.diff(t) < 0):          # not in stamp order within the batch: sort it for the window
            order = np.argsort(t, kind="stable")
            t, c2, f2 = t[order], c2[order], f2[order]
        zero = np.zeros((1, c2.shape[1]))
        C = np.concatenate([zero, np.cumsum(c2, axis=0)])
        F = np.concatenate([zero, np.cumsum(f2, axis=0)])
        first = np.searchsorted(t, stamps - self.window_ns, side="right")
        last = np.searchsorted(t, stamps, side="right")
        sc, sf = np.maximum(C[last] - C[first], 0.0), np.maximum(F[last] - F[first], 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = 100.0 * np.sqrt(sc / sf)
        keep = t > t[-1] - self.window_ns if t.size else slice(0, 0)
        self.t, self.c2, self.f2 = t[keep], c2[keep], f2[keep]
        return np.where(np.isfinite(ratio), ratio, np.nan)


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
    """

    def __init__(self, target: str, joint_names, app_id: str = "ledyn_ros",
                 recording_name: str | None = None, *, model=None, recording_id: str | None = None,
                 max_rate_hz: float = 0.0, window_s: float | None = None, markers: bool = False,
                 prismatic=None, rms_window_s: float = RMS_WINDOW_S, show_prefixes=()):
        self.kind, self.where = parse_target(target)
        self.note = connect_url(target.strip().partition(":")[2])[1] if self.kind == "connect" else None
        names = list(joint_names) if isinstance(joint_names, (list, tuple)) else None
        if not names or not all(isinstance(j, str) and j for j in names):
            raise RerunSinkError(f"must be a non-empty list of names, got {joint_names!r}",
                                 field="joint_names")
        if len(set(names)) != len(names):
            raise RerunSinkError(f"has duplicates: {names}", field="joint_names")
        if not isinstance(app_id, str) or not app_id:
            raise RerunSinkError(f"must be a non-empty string, got {app_id!r}", field="app_id")
        for fld, value in (("recording_name", recording_name), ("recording_id", recording_id)):
            if value is not None and not (isinstance(value, str) and value.strip()):
                raise RerunSinkError(f"must be a non-empty string or None, got {value!r}", field=fld)
        if model is not None and not (hasattr(model, "joint_names") and hasattr(model, "links")):
            raise RerunSinkError(f"must be a RobotModel (load_model), got {type(model).__name__}",
                                 field="model")
        if model is not None and list(model.joint_names) != names:
            raise RerunSinkError(f"model joints {list(model.joint_names)} differ from {names}",
                                 field="model")
        for fld, value in (("max_rate_hz", max_rate_hz), ("rms_window_s", rms_window_s),
                           ("window_s", 0.0 if window_s is None else window_s)):
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value) \
                    or value < 0 or (fld == "rms_window_s" and value == 0):
                raise RerunSinkError(f"must be a finite number ≥ 0{' (> 0)' if fld == 'rms_window_s' else ''}, "
                                     f"got {value!r}", field=fld)
        if prismatic is None:
            prismatic = list(model.prismatic) if model is not None else [False] * len(names)
        prismatic = [bool(p) for p in prismatic]
        if len(prismatic) != len(names):
            raise RerunSinkError(f"needs one flag per joint ({len(names)}), got {len(prismatic)}",
                                 field="prismatic")
        self.joint_names = names
        self.n = len(names)
        self.model = model
        self.prismatic = prismatic
        self.live = self.kind != "save"
        self.window_s = (LIVE_WINDOW_S if self.live else None) if window_s is None else (window_s or None)
        self.rms_window_s = float(rms_window_s)
        self.markers = bool(markers)
        self.app_id = app_id
        self.recording_id = recording_id or str(uuid.uuid4())
        self.recording_name = recording_name or f"{app_id} {time.strftime('%Y-%m-%d %H:%M:%S')}"
        self._period_ns = int(round(1e9 / max_rate_hz)) if max_rate_hz else 0
        self._last_kept: dict[str, int] = {}
        self._joints = [_entity_part(j) for j in names]
        self._links = [_entity_part(l.name) for l in model.links] if model is not None else []
        self._shown = [_prefix(p) for p in show_prefixes]     # tabs laid out before their data comes
        self._state_prefixes: list[str] = list(self._shown)
        self._effort_prefixes: set[str] = set(self._shown)
        self._queue: collections.deque = collections.deque()
        self._split_buf = _Columns()
        self._state_bufs: dict[str, _Columns] = {}
        self._pose_buf = _Columns()
        self._rms = _WindowedRms(int(self.rms_window_s * 1e9), self.n)
        self._last_pose_ns: int | None = None
        # caller-side counts (its thread only) and sender-side counts (the sender's only)
        self.counts = {"queued": 0, "decimated": 0, "overflow": 0, "rejected": 0, "dropped": 0, "reconnects": 0}
        self.last_rejection: str | None = None
        self.error: str | None = None          # set when the background sender failed for good
        self.close_error: str | None = None
        self._lost_since: float | None = None   # monotonic time the viewer went away
        self._lost_reason: str | None = None
        self._next_health = self._next_reconnect = 0.0
        self._closed = False
        self._split_seen = False
        self._blueprint_split = True
        self.path = Path(self.where) if self.kind == "save" else None
        self.viewer: subprocess.Popen | None = None     # the viewer process of a "spawn" sink
        self.url = self.where if self.kind == "connect" else (
            f"rerun+http://127.0.0.1:{SPAWN_PORT}/proxy" if self.kind == "spawn" else None)

        self.rec = rr.RecordingStream(app_id, recording_id=self.recording_id, send_properties=True)
        # Only the message stamps are time here: no wall-clock or tick timelines.
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        self._open_sink()
        self._send_setup()
        self._start_sender()

    # ---- setup
    def _blueprint(self, active_tab: int | None = None) -> rrb.Blueprint:
        # no force-part tabs for a sink that logs joint states of its own and never a split (the sim)
        split = self._split_seen or all(p in self._shown for p in self._state_prefixes)
        self._blueprint_split = split
        return make_blueprint(self.joint_names, self._state_prefixes, with_pose=self.model is not None,
                              with_split=split, prismatic=self.prismatic,
                              effort_prefixes=self._effort_prefixes, window_s=self.window_s,
                              rms_window_s=self.rms_window_s, active_tab=active_tab)

    def blueprint(self, active_tab: int | None = None) -> rrb.Blueprint:
        """The layout of what this sink has logged so far, with tab ``active_tab`` shown."""
        return self._blueprint(active_tab)

    def tabs(self) -> list[str]:
        """The names of the tabs of ``blueprint()``, in order."""
        return blueprint_tab_names(self.joint_names, self._state_prefixes, with_pose=self.model is not None,
                                   with_split=self._blueprint_split)

    def _open_sink(self):
        blueprint = self._blueprint()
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
            self.rec.connect_grpc(self.url, default_blueprint=blueprint)

    def _send_setup(self):
        """What a viewer needs before any sample: the recording's name, the styling, the layout.
        Sent at start and again to a viewer the sink reconnects to."""
        self.rec.send_recording_name(self.recording_name)
        self._log_static()
        for prefix in self._state_prefixes:
            self._log_state_static(prefix)
        self._send_blueprint()

    def _send_blueprint(self):
        """The layout of what has been logged (before anything: the force parts and the pose);
        a sink that only ever logs joint states (the sim arm) gets no empty torque tabs."""
        self.rec.send_blueprint(self._blueprint(), make_active=True, make_default=True)

    def _series(self, path: str, color, name: str, width: float = 1.5):
        self.rec.log(path, rr.SeriesLines(colors=[color], names=[name], widths=[width]), static=True)
        if self.markers:
            self.rec.log(path, rr.SeriesPoints(colors=[color], names=[name], markers=["circle"],
                                               marker_sizes=[2.0 * width]), static=True)

    def _log_static(self):
        units = _units(self.prismatic)
        for k, (j, name, u) in enumerate(zip(self._joints, self.joint_names, units)):
            for part in PARTS:
                self._series(f"torque/{j}/{part}", PART_COLORS[part], f"{part}, {u['force']}", PART_WIDTHS[part])
            color = JOINT_COLORS[k % len(JOINT_COLORS)]
            self._series(f"error/{j}", color, f"{name} error, %")
            self._series(f"error_rms/{j}", color, f"{name} RMS error, %")
        self.rec.log("tolerance", rr.SeriesLines(colors=[TOLERANCE_COLOR], names=[f"{TOLERANCE_PCT:g} % tolerance"],
                                                 widths=[1.0]), static=True)
        if self.model is not None:
            log = self.rec.log
            log("arm", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
            log("arm/base", rr.Points3D([[0.0, 0.0, 0.0]], radii=[0.03], colors=[(90, 90, 90)]),
                static=True)
            for link in self._links:
                log(f"arm/{link}", rr.TransformAxes3D(0.08), static=True)

    def _log_state_static(self, prefix: str):
        for j, name, u in zip(self._joints, self.joint_names, _units(self.prismatic)):
            for fld in STATE_FIELDS:
                unit = u["force" if fld == "effort" else fld]
                label = {"q": "q", "qd": "q̇", "effort": "effort"}[fld]
                self._series(f"{prefix}/{j}/{fld}", STATE_COLORS[fld], f"{name} {label}, {unit}")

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
        t = _stamp(stamp_ns, "stamp_ns")
        parts = _split_parts(split, self.n, None, "split")
        err = _errors(error_pct, self.n, None, "error_pct")
        if not self._keep("", t):
            return False
        self._enqueue(("split", t, parts, err))
        return True

    def log_joint_state(self, stamp_ns: int, q, qd, effort=None, prefix: str = "sim") -> bool:
        """A joint state under ``<prefix>/<joint>/{q,qd,effort}``; with a model also the pose."""
        self._check_open()
        t = _stamp(stamp_ns, "stamp_ns")
        prefix = _prefix(prefix)
        q = _vector(q, self.n, "q")
        qd = _vector(qd, self.n, "qd")
        eff = None if effort is None else _vector(effort, self.n, "effort")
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
        parts = _split_parts(split_batch, self.n, N, "split_batch")
        err = _errors(error_pct_batch, self.n, N, "error_pct_batch")
        self.flush()
        with self._send_lock:
            self._note_split()
            self._send_split(stamps.astype(np.int64), parts, None if error_pct_batch is None else err)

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
                if self.live:
                    self._mind_viewer()
            except Exception as e:  # noqa: BLE001 - broad on purpose: the sender thread's end, whatever rerun's
                # Rust layer raised; it must be reported (status, error), not end the thread unseen
                self.error = f"{type(e).__name__}: {e}"
                return

    @property
    def lost(self) -> bool:
        """True while a live sink's viewer is gone (samples are dropped until it reconnects)."""
        return self._lost_since is not None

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
        if self._lost_since is not None:
            return (f"lost: no viewer at {self.url} for {time.monotonic() - self._lost_since:.0f} s "
                    f"({self._lost_reason}); reconnecting, {c['dropped']} samples dropped{tail}")
        if self.kind == "save":
            return f"saving to {self.path}{tail}"
        return f"streaming to {self.url}" + (f", {c['reconnects']} reconnect(s)" if c["reconnects"] else "") + tail

    def _mind_viewer(self):
        now = time.monotonic()
        if self._lost_since is None:
            if now < self._next_health:
                return
            self._next_health = now + HEALTH_PERIOD_S
            try:
                self.rec.flush(timeout_sec=HEALTH_TIMEOUT_S)
            except RuntimeError as e:
                self._lost_since, self._lost_reason = now, str(e).split(", uri:")[0]
                self._next_reconnect = now
            return
        if now < self._next_reconnect:
            return
        self._next_reconnect = now + RECONNECT_PERIOD_S
        if _listening(self.url, 0.2) is not None:
            return
        self.rec.connect_grpc(self.url, default_blueprint=self._blueprint())
        self._send_setup()
        self._lost_since = self._lost_reason = None
        self.counts["reconnects"] += 1
        self._next_health = now + HEALTH_PERIOD_S

    def _note_split(self):
        if not self._split_seen:
            self._split_seen = True
            if not self._blueprint_split:
                self._send_blueprint()

    def _new_prefix(self, prefix: str, with_effort: bool):
        if prefix not in self._state_bufs:
            self._state_bufs[prefix] = _Columns()
            if prefix not in self._state_prefixes:
                self._log_state_static(prefix)
                self._state_prefixes.append(prefix)
            if with_effort and prefix not in self._effort_prefixes:
                self._effort_prefixes.add(prefix)
            self._send_blueprint()

    def _take_state(self, t: int, prefix: str, q, qd, eff):
        self._new_prefix(prefix, eff is not None)
        self._state_bufs[prefix].add(t, q=q, qd=qd, effort=np.full(self.n, np.nan) if eff is None else eff)
        if self.model is not None and (self._last_pose_ns is None or t < self._last_pose_ns
                                       or t - self._last_pose_ns >= POSE_PERIOD_S * 1e9):
            self._last_pose_ns = t
            self._pose_buf.add(t, q=q)

    def _take(self, item):
        kind = item[0]
        if kind == "split":
            _, t, parts, err = item
            self._note_split()
            self._split_buf.add(t, error=err, **parts)
        elif kind == "state":
            self._take_state(*item[1:])
        else:
            _, t, inertial, coriolis, gravity, total, error_pct, q, qd, prefix = item
            try:
                t = _stamp(t, "stamp_ns")
                parts = _split_parts(_Parts(inertial, coriolis, gravity, total), self.n, None, "split")
                err = _errors(error_pct, self.n, None, "error_pct")
                q, qd, prefix = _vector(q, self.n, "q"), _vector(qd, self.n, "qd"), _prefix(prefix)
            except RerunSinkError as e:
                self.counts["rejected"] += 1
                self.last_rejection = str(e)
                return
            self._note_split()
            self._split_buf.add(t, error=err, **parts)
            self._take_state(t, prefix, q, qd, None)

    def flush(self) -> None:
        """Check and send every queued sample now (the background thread does this on its own)."""
        with self._send_lock:
            queue = self._queue
            while queue:
                self._take(queue.popleft())
            split = self._split_buf.take() if self._split_buf.stamps else None
            states = {p: b.take() for p, b in self._state_bufs.items() if b.stamps}
            pose = self._pose_buf.take() if self._pose_buf.stamps else None
            if self._lost_since is not None:      # nobody to send to: count, keep the RMS window going
                if split is not None:
                    self.counts["dropped"] += len(split[0])
                    self._rms(split[0], split[1]["coriolis"], split[1]["total"])
                return
            self._send_buffered(split, states, pose)

    def _time(self, stamps):
        return [rr.TimeColumn(TIMELINE, timestamp=np.asarray(stamps, dtype="datetime64[ns]"))]

    def _send_split(self, stamps, parts, err):
        idx = self._time(stamps)
        rms = self._rms(stamps, parts["coriolis"], parts["total"])
        for i, j in enumerate(self._joints):
            for part in PARTS:
                self.rec.send_columns(f"torque/{j}/{part}", indexes=idx,
                                      columns=rr.Scalars.columns(scalars=parts[part][:, i]))
            if err is not None:
                self.rec.send_columns(f"error/{j}", indexes=idx, columns=rr.Scalars.columns(scalars=err[:, i]))
            self.rec.send_columns(f"error_rms/{j}", indexes=idx, columns=rr.Scalars.columns(scalars=rms[:, i]))
        ends = np.array([stamps.min(), stamps.max()])
        self.rec.send_columns("tolerance", indexes=self._time(ends),
                              columns=rr.Scalars.columns(scalars=np.full(2, TOLERANCE_PCT)))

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
            self.rec.log("arm/skeleton", rr.LineStrips3D([pts], radii=[0.01], colors=[(120, 120, 255)]))
        self.rec.reset_time()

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


__all__ = ["RerunSink", "RerunSinkError", "parse_target", "connect_url", "make_blueprint", "blueprint_tab_names",
           "viewer_env", "spawn_viewer", "viewer_executable", "PARTS", "TIMELINE", "DEFAULT_URL", "TOLERANCE_PCT"]
