"""The Rerun sink's entity names, styling and layout (blueprint): what a viewer shows, and how.

``make_blueprint`` builds the tabs from plain arguments (the screenshots and the tests use it too);
``SinkLayout`` is one sink's share of it: the joint-state prefixes it has seen, whether it logged a
split, the static styling of its entities (series colours, names, the tolerance line, the arm's
frames), sent to its recording stream at start and again to a viewer it reconnects to.
"""
from __future__ import annotations

import rerun as rr
import rerun.blueprint as rrb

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
RESERVED = ("torque", "error", "error_rms", "tolerance", "arm")   # the sink's own top-level entities


def entity_part(name: str) -> str:
    return rr.escape_entity_path_part(name)


def units(prismatic) -> list[dict[str, str]]:
    """Per joint: the units of its force, position and velocity (N, m, m/s for a prismatic joint)."""
    return [{"force": "N", "q": "m", "qd": "m/s"} if p else {"force": "N·m", "q": "rad", "qd": "rad/s"}
            for p in prismatic]


def prefix_title(prefix: str) -> str:
    return "joint state" if prefix == "state" else f"{prefix} joint state"


def make_blueprint(joint_names, state_prefixes=(), with_pose: bool = False, with_split: bool = True, *,
                   prismatic=None, effort_prefixes=(), window_s: float | None = None,
                   rms_window_s: float = RMS_WINDOW_S, active_tab: int | None = None) -> rrb.Blueprint:
    """Tabs: the force parts (one plot per joint, in its units), the Coriolis error (per sample and
    windowed RMS, fixed 0–100 % with the tolerance line), a tab per joint-state prefix (q and q̇ on
    one plot, the effort of prefixes in ``effort_prefixes`` on its own), and with a model the arm in
    3D. ``window_s``: the plots show the last this many seconds (live); None: everything."""
    joint_units = units(prismatic if prismatic is not None else [False] * len(joint_names))
    joints = [entity_part(j) for j in joint_names]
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
                               for j, name, u in zip(joints, joint_names, joint_units)], name="force parts"))
        tabs.append(rrb.Vertical(
            error_plot("error", f"Coriolis/centripetal error |C/F|·100 per sample, % (report §4.2; "
                                f"{TOLERANCE_PCT:g} % line)"),
            error_plot("error_rms", f"windowed error 100·RMS(C)/RMS(F) over {rms_window_s:g} s, %"),
            name="Coriolis error"))
    for prefix in state_prefixes:
        cells = []
        for j, name, u in zip(joints, joint_names, joint_units):
            motion = plot(origin=f"{prefix}/{j}", contents=["+ $origin/q", "+ $origin/qd"],
                          name=f"{name}: q, {u['q']}; q̇, {u['qd']}")
            if prefix in effort_prefixes:
                cells.append(rrb.Vertical(motion, plot(origin=f"{prefix}/{j}", contents=["+ $origin/effort"],
                                                       name=f"{name}: effort, {u['force']}")))
            else:
                cells.append(motion)
        tabs.append(rrb.Grid(*cells, name=prefix_title(prefix)))
    if with_pose:
        tabs.append(rrb.Spatial3DView(origin="arm", name="arm in 3D"))
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=active_tab), collapse_panels=True)


def blueprint_tab_names(joint_names, state_prefixes=(), with_pose: bool = False, with_split: bool = True):
    """The tab names of ``make_blueprint``, in order (for a screenshot of each)."""
    names = ["force parts", "Coriolis error"] if with_split else []
    names += [prefix_title(p) for p in state_prefixes]
    return names + (["arm in 3D"] if with_pose else [])


class SinkLayout:
    """One sink's layout and static styling on its recording stream ``rec``.

    ``shown``: joint-state prefixes laid out (with their effort) before their data comes. A prefix
    is added when its first state arrives (``add_prefix``); the force-part tabs are left out while
    the sink has logged joint states of its own and never a split (the sim arm), and come back with
    the first split (``note_split``)."""

    def __init__(self, rec, joint_names, prismatic, *, links=(), with_pose: bool = False,
                 window_s: float | None = None, rms_window_s: float = RMS_WINDOW_S, markers: bool = False,
                 shown=()):
        self.rec = rec
        self.joint_names = list(joint_names)
        self.prismatic = list(prismatic)
        self.joints = [entity_part(j) for j in self.joint_names]
        self.links = list(links)
        self.with_pose = with_pose
        self.window_s = window_s
        self.rms_window_s = rms_window_s
        self.markers = markers
        self.shown = list(shown)
        self.state_prefixes: list[str] = list(self.shown)
        self.effort_prefixes: set[str] = set(self.shown)
        self.split_seen = False
        self.blueprint_split = True

    def blueprint(self, active_tab: int | None = None) -> rrb.Blueprint:
        # no force-part tabs for a sink that logs joint states of its own and never a split (the sim)
        split = self.split_seen or all(p in self.shown for p in self.state_prefixes)
        self.blueprint_split = split
        return make_blueprint(self.joint_names, self.state_prefixes, with_pose=self.with_pose,
                              with_split=split, prismatic=self.prismatic,
                              effort_prefixes=self.effort_prefixes, window_s=self.window_s,
                              rms_window_s=self.rms_window_s, active_tab=active_tab)

    def tabs(self) -> list[str]:
        return blueprint_tab_names(self.joint_names, self.state_prefixes, with_pose=self.with_pose,
                                   with_split=self.blueprint_split)

    def send_blueprint(self) -> None:
        """The layout of what has been logged (before anything: the force parts and the pose)."""
        self.rec.send_blueprint(self.blueprint(), make_active=True, make_default=True)

    def send_setup(self, recording_name: str) -> None:
        """What a viewer needs before any sample: the recording's name, the styling, the layout."""
        self.rec.send_recording_name(recording_name)
        self._log_static()
        for prefix in self.state_prefixes:
            self._log_state_static(prefix)
        self.send_blueprint()

    def note_split(self) -> None:
        """A split was logged: the force-part tabs belong in the layout (sent once)."""
        if not self.split_seen:
            self.split_seen = True
            if not self.blueprint_split:
                self.send_blueprint()

    def add_prefix(self, prefix: str, with_effort: bool) -> None:
        """The first state under ``prefix`` in this sink: its styling (unless shown already) and
        the layout with it."""
        if prefix not in self.state_prefixes:
            self._log_state_static(prefix)
            self.state_prefixes.append(prefix)
        if with_effort and prefix not in self.effort_prefixes:
            self.effort_prefixes.add(prefix)
        self.send_blueprint()

    def _series(self, path: str, color, name: str, width: float = 1.5):
        self.rec.log(path, rr.SeriesLines(colors=[color], names=[name], widths=[width]), static=True)
        if self.markers:
            self.rec.log(path, rr.SeriesPoints(colors=[color], names=[name], markers=["circle"],
                                               marker_sizes=[2.0 * width]), static=True)

    def _log_static(self):
        for k, (j, name, u) in enumerate(zip(self.joints, self.joint_names, units(self.prismatic))):
            for part in PARTS:
                self._series(f"torque/{j}/{part}", PART_COLORS[part], f"{part}, {u['force']}", PART_WIDTHS[part])
            color = JOINT_COLORS[k % len(JOINT_COLORS)]
            self._series(f"error/{j}", color, f"{name} error, %")
            self._series(f"error_rms/{j}", color, f"{name} RMS error, %")
        self.rec.log("tolerance", rr.SeriesLines(colors=[TOLERANCE_COLOR], names=[f"{TOLERANCE_PCT:g} % tolerance"],
                                                 widths=[1.0]), static=True)
        if self.with_pose:
            log = self.rec.log
            log("arm", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
            log("arm/base", rr.Points3D([[0.0, 0.0, 0.0]], radii=[0.03], colors=[(90, 90, 90)]),
                static=True)
            for link in self.links:
                log(f"arm/{link}", rr.TransformAxes3D(0.08), static=True)

    def _log_state_static(self, prefix: str):
        for j, name, u in zip(self.joints, self.joint_names, units(self.prismatic)):
            for fld in STATE_FIELDS:
                unit = u["force" if fld == "effort" else fld]
                label = {"q": "q", "qd": "q̇", "effort": "effort"}[fld]
                self._series(f"{prefix}/{j}/{fld}", STATE_COLORS[fld], f"{name} {label}, {unit}")
