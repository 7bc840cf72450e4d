"""ledyn_live --estimate-payload's Rerun plots (issue 25, item 3): the payload estimator's estimate
against time beside what the sim carries and what the node carries, and the tracking error.

    plots = PayloadPlots(plots_target("save:out/pickup.rrd"))    # -> save:out/pickup.payload.rrd
    plots.take("estimator", stamp_ns, values)     # a /diagnostics status's key/values, as strings
    plots.take("sim", stamp_ns, values)           # ... of the sim arm, and "node" of inverse_dynamics
    plots.close()

Everything comes from what the three already publish on ``/diagnostics`` (ledyn_live's monitor reads
it anyway): the estimator's ``estimate_mass_kg``, ``estimate_com_m``, ``sigma_mass_kg``,
``sigma_com_m``, ``state``, ``published_mass_kg``, ``residual_rms_nm``; the sim's ``payload_kg``,
``payload_com_m`` and ``tracking_error_rms_rad``/``_max_rad`` (over the states of its period); the
node's ``payload_mass_kg`` and ``payload_com_m``. So the points are as dense as the statuses
(ledyn_live sets 0.25 s with these plots).

A recording of its own (application ``ledyn_live``, so its layout is its own, beside the node's
``ledyn_ros`` recording in one viewer), one timeline, ``stamp``, the loop's clock as the node's
recording has it: a status of the node or the estimator (``use_sim_time``) is at its header stamp;
the sim's header is its wall clock, so its values are put at start + ``sim_time_s``, the start
being its header stamp − ``wall_time_s`` (both taken when it published: within a millisecond).

Entity tree:
    payload/mass/{estimate,published,sim,node}         kg
    payload/com/{x,y,z}/{estimate,sim,node}            m, in the last link's frame (the estimate's
                                                       NaN, a gap, while its mass is < COM_MIN_MASS_KG)
    payload/sigma/{mass,com}                           the estimate's σ, kg and m (the COM's: a gap too)
    payload/state                                      0 converging, 1 idle, 2 holding
    payload/residual_rms                               N·m, what the change detection weighs
    payload/log                                        a line at each change of state
    tracking_error/{rms,max}                           q_ref − q over the joints, rad, per sim period
"""
from __future__ import annotations

import math
import uuid
from collections import Counter

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from .rerun_layout import TIMELINE
from .rerun_sink import RecordingTarget, parse_target

APP_ID = "ledyn_live"
STATES = ("converging", "idle", "holding")
SOURCES = {"estimate": (80, 160, 255), "published": (190, 130, 255), "sim": (90, 200, 90), "node": (255, 160, 40)}
WIDTHS = {"estimate": 6.0, "node": 4.5, "published": 3.0, "sim": 1.5}   # drawn in this order: each shows under the next
AXES = ("x", "y", "z")
BATCH_S = 1.0                   # the recording stream sends what was logged this often (plots lag this much)
COM_MIN_MASS_KG = 0.05
TRACKING_RANGE_RAD = (0.0, 0.5)  # the tracking error plot's range: a loaded wrist's 0.05 rad seen, a knock cut          # the estimate's COM is plotted while its mass is at least this


def plots_target(node_target: str) -> str:
    """Where the payload plots go for the node's ``--rerun`` target: ``save:<stem>.payload.rrd``
    beside the node's file, or the node's viewer (``spawn``: the one it starts, at the default URL)."""
    kind, where = parse_target(node_target)
    if kind == "save":
        return "save:" + (where[:-len(".rrd")] + ".payload.rrd")
    return "connect" if kind == "spawn" else node_target


def _number(text) -> float:
    try:
        v = float(text)
    except (TypeError, ValueError):
        return math.nan
    return v if math.isfinite(v) else math.nan


def _vector(text) -> list[float]:
    parts = str(text).split() if text is not None else []
    return [_number(p) for p in parts] if len(parts) == 3 else [math.nan] * 3


TABS = ("payload", "estimator")


def blueprint(active_tab: int | None = None) -> rrb.Blueprint:
    """The two tabs of the module doc (``TABS``), tab ``active_tab`` shown."""
    def plot(origin, name, **kw):
        return rrb.TimeSeriesView(origin=origin, name=name, **kw)
    return rrb.Blueprint(rrb.Tabs(
        rrb.Vertical(
            plot("payload/mass", "payload mass, kg: the estimate, what the estimator published, the sim, the node"),
            rrb.Horizontal(*[plot(f"payload/com/{a}", f"COM {a}, m (last link's frame)") for a in AXES]),
            plot("tracking_error", f"tracking error q_ref − q, rad: RMS and max over each sim period "
                                   f"(0–{TRACKING_RANGE_RAD[1]:g} rad shown; zoom out for more)",
                 axis_y=rrb.ScalarAxis(range=TRACKING_RANGE_RAD, zoom_lock=False)),
            name="payload"),
        rrb.Vertical(
            rrb.Horizontal(plot("payload/sigma/mass", "σ of the estimated mass, kg"),
                           plot("payload/sigma/com", "σ of the estimated COM, m")),
            plot("payload/state", "state: 0 converging, 1 idle, 2 holding"),
            plot("payload/residual_rms", "residual RMS, N·m"),
            rrb.TextLogView(origin="payload/log", name="changes of state"),
            name="estimator"),
        active_tab=active_tab), collapse_panels=True)


class PayloadPlots:
    """The recording of the module doc on ``target`` (a ``RerunSink`` target; ``plots_target``).
    A file opens at once; a viewer at the node's first status (the viewer it spawns is up by then;
    statuses before it are left out), and a viewer that is not there is said in ``error`` and the
    plots stay off. ``take`` never raises:
    a value that is no number is left out, counted in ``counts["unreadable"]``."""

    def __init__(self, target: str, recording_name: str = "ledyn_live payload"):
        # statuses come a few per second: chunks of a second's rows, not one row each (a third of the file)
        self.rec = rr.RecordingStream(APP_ID, recording_id=str(uuid.uuid4()), send_properties=True,
                                      batcher_config=rr.ChunkBatcherConfig(flush_tick=BATCH_S))
        self.rec.set_log_time_enabled(False)
        self.rec.set_log_tick_enabled(False)
        self.target = RecordingTarget(target, self.rec)
        self.recording_name = recording_name
        self.opened = self.closed = False
        self.error: str | None = None
        self.counts: Counter = Counter()
        self._sim_start_ns: int | None = None
        self._state: str | None = None
        if self.target.kind == "save":
            self._open()

    @property
    def where(self) -> str:
        return str(self.target.path) if self.target.kind == "save" else str(self.target.url)

    def _open(self) -> bool:
        if self.opened or self.error is not None or self.closed:
            return self.opened
        from .rerun_columns import RerunSinkError
        try:
            self.target.open(blueprint())
        except RerunSinkError as e:
            self.error = str(e)
            return False
        self.opened = True
        self.rec.send_recording_name(self.recording_name)
        self._log_static()
        return True

    def _series(self, path: str, color, name: str, width: float = 2.0):
        self.rec.log(path, rr.SeriesLines(colors=[color], names=[name], widths=[width]), static=True)

    def _log_static(self):
        for src, color in SOURCES.items():
            self._series(f"payload/mass/{src}", color, f"{src}, kg", WIDTHS[src])
            if src != "published":
                for a in AXES:
                    self._series(f"payload/com/{a}/{src}", color, f"{src}, m", WIDTHS[src])
        self._series("payload/sigma/mass", (80, 160, 255), "σ mass, kg")
        self._series("payload/sigma/com", (255, 90, 80), "σ COM, m")
        self._series("payload/state", (235, 235, 235), "state")
        self._series("payload/residual_rms", (200, 140, 100), "residual RMS, N·m")
        self._series("tracking_error/rms", (255, 90, 80), "RMS, rad")
        self._series("tracking_error/max", (255, 160, 40), "max, rad")

    def _scalar(self, path: str, value: float):
        if math.isnan(value):
            self.counts["unreadable"] += 1
            return
        self.rec.log(path, rr.Scalars(value))

    def take(self, who: str, stamp_ns: int, values: dict) -> None:
        """One status of ``who`` ("estimator", "sim" or "node") stamped ``stamp_ns``."""
        if not self.opened and self.target.live and who != "node":
            return                     # a viewer: opened with the node's first status (it is up then)
        if not self._open():
            return
        if who == "sim":
            stamp_ns = self._sim_stamp(stamp_ns, values)
            if stamp_ns is None:
                return
        self.rec.set_time(TIMELINE, timestamp=np.datetime64(int(stamp_ns), "ns"))
        try:
            if who == "estimator":
                self._estimator(values)
            elif who == "sim":
                self._sim(values)
            elif who == "node":
                self._source("node", values.get("payload_mass_kg"), values.get("payload_com_m"))
        finally:
            self.rec.reset_time()
        self.counts[who] += 1

    def _sim_stamp(self, header_ns: int, values: dict) -> int | None:
        sim_t, wall_t = _number(values.get("sim_time_s")), _number(values.get("wall_time_s"))
        if math.isnan(sim_t) or math.isnan(wall_t):
            self.counts["unreadable"] += 1
            return None
        if self._sim_start_ns is None:
            self._sim_start_ns = int(header_ns - round(wall_t * 1e9))
        return self._sim_start_ns + int(round(sim_t * 1e9))

    def _source(self, src: str, mass, com):
        m = _number(mass)
        self._scalar(f"payload/mass/{src}", m)
        if src == "estimate" and not m >= COM_MIN_MASS_KG:
            # the COM of (next to) no mass is undetermined, metres either way: a gap (NaN) in the line
            for a in AXES:
                self.rec.log(f"payload/com/{a}/{src}", rr.Scalars(math.nan))
            return
        for a, c in zip(AXES, _vector(com)):
            self._scalar(f"payload/com/{a}/{src}", c)

    def _estimator(self, v: dict):
        self._source("estimate", v.get("estimate_mass_kg"), v.get("estimate_com_m"))
        if v.get("published_mass_kg", "(none)") != "(none)":
            self._scalar("payload/mass/published", _number(v["published_mass_kg"]))
        self._scalar("payload/sigma/mass", _number(v.get("sigma_mass_kg")))
        if _number(v.get("estimate_mass_kg")) >= COM_MIN_MASS_KG:
            self._scalar("payload/sigma/com", _number(v.get("sigma_com_m")))
        else:                          # as the COM itself: a gap
            self.rec.log("payload/sigma/com", rr.Scalars(math.nan))
        self._scalar("payload/residual_rms", _number(v.get("residual_rms_nm")))
        state = v.get("state")
        if state in STATES:
            self.rec.log("payload/state", rr.Scalars(float(STATES.index(state))))
        if state != self._state:
            self.rec.log("payload/log", rr.TextLog(f"{self._state or 'start'} -> {state}: estimate "
                                                    f"{v.get('estimate_mass_kg', '?')} kg"))
            self._state = state

    def _sim(self, v: dict):
        self._source("sim", v.get("payload_kg"), v.get("payload_com_m"))
        if _number(v.get("tracking_error_samples")) > 0:       # nan (unreadable) is not
            self._scalar("tracking_error/rms", _number(v.get("tracking_error_rms_rad")))
            self._scalar("tracking_error/max", _number(v.get("tracking_error_max_rad")))

    def close(self) -> None:
        """Finish the file (or the connection). Never raises."""
        self.closed = True
        if self.opened:
            self.opened = False
            self.error = self.target.finish() or self.error
