"""The parameters of every node, declared in one table per node.

A :class:`Param` says everything about one parameter: name, default (whose type is the
parameter's), description, allowed strings, numeric range, whether it is read-only, and any
further check. A :class:`Spec` is one node's table: it declares the parameters on the node with
their descriptors (``ros2 param describe`` shows description and range), checks every value the
same way at start-up (a bad one raises :class:`StartupError` naming it) and at run time
(:meth:`Spec.refuse`), and renders the Markdown tables of README.md and doc/ (``markdown``,
:func:`update_doc_blocks`), so the docs cannot drift from the code.

Add a parameter to a node by adding a :class:`Param` to its spec below; rewrite the doc tables
with ``python -m ledyn_ros.ros.params README.md doc/*.md``.
"""
from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass, replace
from typing import Callable

import rclpy.exceptions
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.parameter import Parameter

from ledyn_ros.bags import topics
from ledyn_ros.dynamics.model import PAYLOAD_MODELS

from . import qos
from .runtime import EXECUTORS, StartupError

STRINGS = Parameter.Type.STRING_ARRAY   # default of a string array that is empty by default
NUMBERS = "numbers"                     # default of "one number or a list", unset by default

PARTS = topics.PARTS
STATE_SOURCES = topics.STATE_SOURCES
CLOCKS = ("wall", "sim")
INTEGRATORS = ("euler", "implicit", "implicitfast", "rk4")   # ledyn_ros.sim.mjmodel.INTEGRATORS (mujoco-free)
FROM_DESCRIPTION = "robot_description"      # the value of the node's `model` that takes a URDF


@dataclass(frozen=True)
class Param:
    name: str
    default: object                # a value; STRINGS (empty string array) or NUMBERS (unset)
    description: str
    choices: tuple = ()            # allowed strings (each entry, for string arrays)
    range: tuple | None = None     # (min, max) of a number (of each number, for NUMBERS); max may be inf
    low_open: bool = False         # the minimum itself is not allowed: min < value
    read_only: bool = False
    check: Callable | None = None  # value -> reason it is refused, or None
    brief: str = ""                # the short meaning README's table shows (else the description)

    @property
    def kind(self) -> str:
        d = self.default
        if d is NUMBERS:
            return "numbers"
        if d is STRINGS or isinstance(d, (list, tuple)):
            return "strings"
        if isinstance(d, bool):
            return "bool"
        if isinstance(d, int):
            return "integer"
        if isinstance(d, float):
            return "double"
        return "string"

    def range_text(self) -> str:
        lo, hi = (f"{v}" if self.kind == "integer" else f"{v:g}" for v in self.range)
        low = f"> {lo}" if self.low_open else f">= {lo}"
        return low if math.isinf(self.range[1]) else f"{low} and <= {hi}"

    def descriptor(self) -> ParameterDescriptor:
        d = self.description
        if self.choices:
            d += f" One of: {', '.join(self.choices)}."
        desc = ParameterDescriptor(description=d, read_only=self.read_only,
                                   dynamic_typing=self.kind == "numbers")
        if self.range is not None and self.kind == "integer":
            desc.integer_range = [IntegerRange(from_value=int(self.range[0]), to_value=int(self.range[1]), step=1)]
        elif self.range is not None and self.kind == "double":
            desc.floating_point_range = [FloatingPointRange(from_value=float(self.range[0]),
                                                            to_value=float(self.range[1]), step=0.0)]
        if self.range is not None:
            desc.additional_constraints = ("each " if self.kind == "numbers" else "") + self.range_text()
        elif self.choices:
            desc.additional_constraints = f"one of {list(self.choices)}"
        return desc

    def reason(self, value) -> str | None:
        """Why ``value`` is refused (None: fine). Types are rclpy's check; ``NUMBERS`` come normalised
        (a list of floats or None, see :func:`numbers`)."""
        name = self.name
        if self.kind == "strings" and self.choices:
            bad = [v for v in value if v not in self.choices]
            if bad:
                return f"{name}: unknown value(s) {bad}, expected some of {list(self.choices)}"
        elif self.choices and value not in self.choices:
            return f"{name} must be one of {list(self.choices)}, got {value!r}"
        if self.kind in ("double", "integer", "numbers"):
            for v in ([value] if self.kind != "numbers" else value or ()):
                if not math.isfinite(v):
                    return f"{name} must be finite, got {v}"
                if self.range is not None:
                    lo, hi = self.range
                    if v < lo or v > hi or (self.low_open and v == lo):
                        return f"{name} must be {self.range_text()}, got {v}"
        return self.check(value) if self.check is not None else None


def numbers(name: str, value) -> list[float] | None:
    """A ``NUMBERS`` parameter's value as floats: unset -> None, one number -> [x]; else StartupError."""
    if value is None:
        return None
    items = list(value) if isinstance(value, (list, tuple)) or hasattr(value, "tolist") else [value]
    if any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in items):
        raise StartupError(f"parameter '{name}' must be numbers, got {value!r}")
    return [float(v) for v in items]


class Spec:
    """The parameter table of one node."""

    def __init__(self, node: str, params):
        self.node = node
        self.params = tuple(params)
        self.by_name = {p.name: p for p in self.params}
        if len(self.by_name) != len(self.params):
            raise ValueError(f"{node}: a parameter is listed twice")

    def __iter__(self):
        return iter(self.params)

    def __getitem__(self, name: str) -> Param:
        return self.by_name[name]

    def names(self) -> list[str]:
        return [p.name for p in self.params]

    def check(self, name: str, value) -> str | None:
        spec = self.by_name.get(name)
        return None if spec is None else spec.reason(value)

    def declare(self, node, defaults: dict | None = None) -> dict:
        """Declare every parameter on ``node`` (``defaults`` override the table's) and return the
        values, each checked; StartupError names the first bad one."""
        values = {}
        for spec in self.params:
            default = (defaults or {}).get(spec.name, spec.default)
            try:
                node.declare_parameter(spec.name, None if default is NUMBERS else default, spec.descriptor())
                try:
                    value = node.get_parameter(spec.name).value
                except rclpy.exceptions.ParameterUninitializedException:
                    # an empty string array cannot be declared as a value (rclpy types [] as bytes)
                    node.set_parameters([Parameter(spec.name, STRINGS, [])])
                    value = []
            except (rclpy.exceptions.InvalidParameterValueException,
                    rclpy.exceptions.InvalidParameterTypeException) as exc:
                raise StartupError(f"parameter '{spec.name}': {exc}{_type_hint(spec, exc)}") from None
            if spec.kind == "numbers":
                value = numbers(spec.name, value)
            elif spec.kind == "strings":
                value = list(value)
            reason = spec.reason(value)
            if reason:
                raise StartupError(f"parameter '{spec.name}': {reason}")
            values[spec.name] = value
        return values

    def refuse(self, params) -> SetParametersResult | None:
        """The refusal of the first bad value among ``params`` set at run time, or None."""
        for p in params:
            reason = self.check(p.name, p.value)
            if reason:
                return SetParametersResult(successful=False, reason=reason)
        return None

    # ---- documentation ------------------------------------------------------------------------
    def markdown(self, brief: bool = False) -> str:
        """The Markdown table of the parameters: full (doc/) or brief (README: default and meaning)."""
        if brief:
            rows = ["| parameter | default | meaning |", "|---|---|---|"]
            rows += [f"| `{p.name}` | {_default_text(p)} | {p.brief or p.description} |" for p in self.params]
        else:
            rows = ["| parameter | type | default | range / values | run time | meaning |",
                    "|---|---|---|---|---|---|"]
            rows += [f"| `{p.name}` | {_TYPE_TEXT[p.kind]} | {_default_text(p)} | {_values_text(p)} | "
                     f"{'read-only' if p.read_only else 'settable'} | {p.description} |" for p in self.params]
        return "\n".join(rows)


def _type_hint(spec: Param, exc: Exception) -> str:
    """What to write instead, for the type mistake ROS users make most: a whole number given to a
    double parameter (``-p diagnostics_period:=60``), which rclpy types as an integer and refuses."""
    given = re.search(r"to '(-?\d+)' of type 'INTEGER'", str(exc))
    if spec.kind == "double" and given:
        return f" (a double is written with a decimal point: {spec.name}:={given.group(1)}.0)"
    return ""


_TYPE_TEXT = {"numbers": "double or double[]", "strings": "string[]", "bool": "bool", "integer": "integer",
              "double": "double", "string": "string"}


def _default_text(p: Param) -> str:
    if p.kind == "numbers":
        return "unset"
    if p.kind == "strings":
        return "`[" + ", ".join(p.default if isinstance(p.default, (list, tuple)) else ()) + "]`"
    if p.kind == "bool":
        return f"`{str(p.default).lower()}`"
    if p.kind == "string":
        return f"`{p.default}`" if p.default else '`""`'
    return f"`{p.default!r}`"


def _values_text(p: Param) -> str:
    parts = []
    if p.choices:
        parts.append(", ".join(f"`{c}`" for c in p.choices))
    if p.range is not None:
        parts.append(("each " if p.kind == "numbers" else "") + p.range_text().replace(">=", "≥")
                     .replace("<=", "≤"))
    return "; ".join(parts)


# what ~/effort_command sums when command_terms is empty: never the inertial part of an estimated q̈
DEFAULT_COMMAND_TERMS = {topics.REFERENCE: PARTS, topics.JOINT_STATES: ("coriolis", "gravity")}


def command_terms(state_source: str, given) -> tuple:
    """The parts ~/effort_command sums: ``given`` (command_terms), or the default for the source."""
    return tuple(given) if given else DEFAULT_COMMAND_TERMS[state_source]


# ---- checks beyond type, range and choices ------------------------------------------------------
def _distinct(what: str, one_of: tuple = ()):
    """Names listed at most once, none empty; with ``one_of``, at least one of them."""
    def check(value):
        items = list(value)
        if one_of and not items:
            return f"{what} must name at least one of " + ", ".join(one_of)
        if any(not v for v in items):
            return f"{what}: empty name"
        if len(set(items)) != len(items):
            return f"{what}: a name is listed twice in {items}"
        return None
    return check


def _node_names(what: str):
    def check(value):
        if any(not v or v.endswith("/") for v in value):
            return f"{what}: an empty node name in {list(value)}"
        return None
    return check


def _plain_name(what: str):
    def check(value):
        if not value or "/" in value or "\\" in value or value in (".", "..") or "\0" in value:
            return f"{what} must be a plain name (no path separators, not '.' or '..'), got {value!r}"
        return None
    return check


def _rerun_target(value) -> str | None:
    if value and not (value in ("spawn", "connect") or value.startswith("connect:") or value.startswith("save:")):
        return (f"rerun must be '', 'spawn', 'connect', 'connect:<port>', 'connect:<url>' or 'save:<path.rrd>', "
                f"got {value!r}")
    return None


# ---- parameters more than one node has ----------------------------------------------------------
MODEL = Param("model", "puma560", "Robot model: a name from config/ (puma560, stanford, planar2) or a YAML "
              "or URDF path.", read_only=True)
WARN_PERIOD = Param("warn_period", 5.0, "Least time between two warnings of the same rejection reason, s.",
                    range=(0.0, 3600.0), brief="warning throttle per reason, s")
EXECUTOR = Param("executor", "events", "Executor the node spins with: rclpy's EventsExecutor (faster) or the "
                 "SingleThreadedExecutor.", choices=EXECUTORS, read_only=True,
                 brief="`events` or `single_threaded`")
RERUN = Param("rerun", "", "Stream to Rerun: '' (off), 'spawn', 'connect', 'connect:<port>', 'connect:<url>' "
              "or 'save:<path.rrd>'.", read_only=True, check=_rerun_target,
              brief="`spawn`, `connect[:port or url]` or `save:<file.rrd>`: live plots")
RERUN_MAX_RATE = Param("rerun_max_rate", 0.0, "Log at most this many samples per second (of stamp time) to "
                       "Rerun; 0 = every sample. At 1 kHz, 100 keeps the plots and cuts the sink's cost "
                       "(doc/demo.md).", range=(0.0, 100000.0), read_only=True,
                       brief="log at most this many samples/s to Rerun (0: all)")
RERUN_RECORDING_ID = Param("rerun_recording_id", "", "Rerun recording id: the node and the sim arm given the "
                           "same one write one recording (overlaid in one viewer); empty = a new one per run.",
                           read_only=True, brief="one Rerun recording for node and sim (empty: a new one)")
INF = math.inf

# ---- inverse_dynamics ---------------------------------------------------------------------------
INVERSE_DYNAMICS = Spec("inverse_dynamics", (
    replace(MODEL, description="Robot model: a name from config/ (puma560, stanford, planar2), a YAML or "
            "URDF path, or 'robot_description' to take a URDF from the robot_description parameter or topic.",
            brief="model name, YAML/URDF path, or `robot_description`"),
    Param("robot_description", "", "URDF text used when model is 'robot_description' (at most 10 MB; a "
          "model name or a path is refused); empty: wait for the robot_description topic (std_msgs/String, "
          "transient-local). Settable at run time.",
          brief="URDF text (else the `robot_description` topic)"),
    Param("root_link", "", "URDF models: the link the robot is fixed to (a fixed base is assumed); empty: the "
          "URDF's root link.", read_only=True, brief="URDF: the link the robot is fixed to; empty: the URDF's root"),
    Param("tip_link", "", "URDF models: the last link of the chain to compute for (root_link to tip_link); "
          "moving joints off it are held rigid at their latest measured joint_states position (else 0). "
          "Empty: the whole tree below root_link.", read_only=True,
          brief="URDF: the chain root_link → tip_link (the controlled arm); empty: the whole tree"),
    Param("gravity", NUMBERS, "URDF models: gravity in the root link's frame, 3 numbers, m/s²; unset: 0 0 -9.81.",
          read_only=True, check=lambda v: None if v is None or len(v) == 3 else
          f"gravity must be 3 numbers (x y z, m/s²), got {len(v)}",
          brief="URDF: gravity in the root link's frame, m/s² (unset: 0 0 -9.81)"),
    Param("inertia_tolerance", 0.0, "URDF models: relative slack on the triangle inequality of each body's "
          "inertia (real descriptions slightly off); a body admitted by it is logged.", range=(0.0, 0.5),
          read_only=True, brief="URDF: slack on the inertia triangle inequality"),
    Param("joint_names", STRINGS, "Names of the model's joints in incoming and outgoing messages, in model "
          "order; empty: the model's own names. Messages are matched by name in any order; extra joints are "
          "ignored.", read_only=True, check=_distinct("joint_names"),
          brief="names of the model's joints in messages (matched by name, any order); empty: the model's"),
    Param("state_source", "joint_states", "Which input drives the outputs: measured joint_states "
          "(acceleration estimated) or the reference trajectory (exact feed-forward).", choices=STATE_SOURCES,
          brief="which input drives the output"),
    Param("acceleration_cutoff_hz", 0.0, "Cut-off of the first-order low-pass on the acceleration "
          "estimated from joint_states velocities, and on the velocity estimated from positions where a "
          "message has none (one filter for both), Hz; 0 = no filter.", range=(0.0, 100000.0),
          brief="first-order low-pass on the estimated q̈, Hz (0: off)"),
    Param("acceleration_max_dt", 0.5, "A gap between joint_states stamps longer than this (s) restarts "
          "the acceleration estimate (zero acceleration, flagged) and the velocity estimate from positions; "
          "0 = no limit.", range=(0.0, 3600.0),
          brief="a longer gap (s) restarts the estimate"),
    Param("joint_states_max_skew", 0.005, "joint_states in several messages (a driver or controller each): a "
          "state is answered when every model joint has been updated since the last answer, all within this "
          "many seconds of each other, stamped with the newest part; a part further than this from the first "
          "of a pending state gives that state up (stale_joint). 0: the parts must carry one stamp.",
          range=(0.0, 1.0), brief="joint_states in parts: how far apart (s) the parts of one state may be"),
    Param("joint_states_depth", qos.JOINT_STATES_DEPTH, "History depth of the joint_states reader (best "
          "effort, volatile: sensor-data QoS, whose own depth is 5): at 1 kHz a stall of up to this many "
          "ms costs latency instead of samples.", range=(1, 10000), read_only=True,
          brief="history of the `joint_states` reader: at 1 kHz, ms of stall absorbed without loss"),
    Param("payload_model", "rigid_body", "How the payload joins the last link: rigid_body (mass, COM and "
          "inertia, parallel-axis theorem) or paper (report eq. 18: the last link scaled by the mass; COM "
          "and inertia of the message ignored). Refused at run time if the current payload does not fit.",
          choices=PAYLOAD_MODELS, brief="`rigid_body` (parallel axis) or `paper` (report eq. 18)"),
    Param("command_terms", STRINGS, "Parts summed into ~/effort_command (JointGroupEffortController), "
          "each at most once; empty: by state_source, all three from the reference, coriolis and gravity "
          "from joint_states (the inertial part from q̈ differenced from the arm's own velocities would "
          "feed the arm's acceleration back into it). friction: the joints' friction of ~/friction "
          "(the model's <dynamics>), never in the defaults.", choices=PARTS + (topics.FRICTION,),
          check=_distinct("command_terms"),
          brief="parts summed into `~/effort_command` (and `friction`); empty: by `state_source` (doc/sim.md)"),
    Param("diagnostics_period", 1.0, "Period of the /diagnostics status, s.", range=(0.05, 60.0),
          read_only=True, brief="diagnostics rate, s"),
    WARN_PERIOD,
    EXECUTOR,
    Param("record", False, "Record every message received and published to an MCAP bag in bag_dir.",
          read_only=True, brief="record everything seen and published to an MCAP bag"),
    Param("bag_dir", "bags", "Folder of the bags written when record is true (a new, timestamped folder "
          "inverse_dynamics_<time> in it).", read_only=True, brief="where `record` puts its bags"),
    RERUN,
    RERUN_MAX_RATE,
    RERUN_RECORDING_ID,
    Param("stamp_future_limit", 60.0, "A state stamped more than this (s) ahead of the node's clock is "
          "rejected (stamp_future); 0 = no limit. Not checked while a simulated clock reads zero.",
          range=(0.0, 1e6), brief="a state stamped further ahead of the node's clock (s) is rejected; 0: off"),
    Param("clock_reset_step", 1.0, "A stamp at least this much (s) before the last accepted one of its "
          "input is a clock reset: the order check and the acceleration estimate restart from it "
          "(counted as clock_reset); smaller steps back are rejected (stamp_backwards). 0 = never.",
          range=(0.0, 1e6), brief="a step back in stamps this large (s) is a clock reset; 0: never"),
    Param("clock_reset_after", 10, "This many stamp_backwards rejections in a row (each stamp later than "
          "the one before) also restart the order check from the last of them (clock_reset); 0 = never.",
          range=(0, 1000000), brief="so many `stamp_backwards` in a row are a clock reset; 0: never"),
    Param("velocity_limit_factor", 3.0, "A state whose velocity on a joint is above this multiple of the "
          "joint's velocity limit (URDF <limit velocity>, YAML limits.velocity) is refused (velocity_limit), "
          "not answered; joints without a limit are not checked; 0 = off.", range=(0.0, 1e6),
          brief="a velocity above this × the model's limit is refused; 0: off"),
    Param("position_limit_margin", 3.0, "A state whose position on a joint with limits (lower < upper) "
          "is more than this (rad or m) outside them is refused (position_limit), not answered: far "
          "outside, a position no arm of this model reaches (degrees sent as radians, garbage); joints "
          "without limits are not checked; negative = off.", range=(-1.0, 1e6),
          brief="a position this far (rad or m) outside the model's limits is refused; negative: off"),
    Param("payload_publishers", STRINGS, "Nodes allowed to publish on payload (names, or "
          "/namespace/name); empty: any node (with a warning at start). A payload is taken only while "
          "every publisher on the topic is allowed, else refused (unauthorized).", read_only=True,
          check=_node_names("payload_publishers"), brief="nodes allowed to publish `payload`; empty: any"),
    Param("robot_description_publishers", STRINGS, "Nodes allowed to publish on robot_description, as "
          "payload_publishers.", read_only=True, check=_node_names("robot_description_publishers"),
          brief="nodes allowed to publish `robot_description`; empty: any"),
))

# ---- sim_arm ------------------------------------------------------------------------------------
_SIM_VECTOR = " One number for all joints or one per joint (model order)"
SIM_ARM = Spec("sim_arm", tuple(replace(p, read_only=True) for p in (
    MODEL,
    Param("timestep", 1e-3, "MuJoCo physics step, s.", range=(0.0, 0.1), low_open=True),
    Param("integrator", "rk4", "MuJoCo integrator.", choices=INTEGRATORS),
    Param("publish_rate", 1000.0, "Rate of joint_states in real time, Hz (rounded to a whole number of "
          "steps).", range=(0.0, INF), low_open=True),
    Param("kp", NUMBERS, "PD position gains (N·m/rad, N/m)." + _SIM_VECTOR + "; unset: from pd_bandwidth.",
          range=(0.0, INF)),
    Param("kd", NUMBERS, "PD velocity gains." + _SIM_VECTOR + "; unset: from pd_bandwidth.", range=(0.0, INF)),
    Param("pd_bandwidth", 4.0, "Bandwidth of the derived PD gains, Hz (Kp = M_ii w², Kd = 2 zeta w M_ii).",
          range=(0.0, INF), low_open=True),
    Param("pd_damping_ratio", 1.0, "Damping ratio zeta of the derived PD gains.", range=(0.0, INF)),
    Param("feedforward_timeout", 0.1, "Feed-forward older than this (s) is dropped (0 applies none).",
          range=(0.0, INF)),
    Param("max_effort", NUMBERS, "Clip the applied joint force to +-this." + _SIM_VECTOR + "; unset: no clip.",
          range=(0.0, INF)),
    Param("damping", NUMBERS, "Joint viscous damping (N·m·s/rad)." + _SIM_VECTOR + "; unset: the model's "
          "<dynamics damping> (none without).",
          range=(0.0, INF)),
    Param("armature", NUMBERS, "Joint armature (rotor inertia)." + _SIM_VECTOR + "; unset: the model's "
          "<dynamics ledyn:armature> (none without).",
          range=(0.0, INF)),
    Param("frictionloss", NUMBERS, "Joint dry (Coulomb) friction, N·m or N." + _SIM_VECTOR + "; unset: the "
          "model's <dynamics friction> (none without).", range=(0.0, INF)),
    Param("payload_mass", 0.0, "The payload the sim carries (its own, never the node's payload topic), kg; "
          "0: none. Taken from the start, or at the times in payload_at.", range=(0.0, INF)),
    Param("payload_com", NUMBERS, "Its centre of mass in the last link's frame, m: 3 numbers; unset: 0, 0, 0.",
          check=lambda v: None if v is None or len(v) == 3 else f"payload_com needs 3 numbers (x, y, z), got {v}"),
    Param("payload_inertia", NUMBERS, "Its inertia about its centre of mass, last link's axes, kg·m²: 6 "
          "numbers ixx, iyy, izz, ixy, ixz, iyz; unset: a point mass.",
          check=lambda v: None if v is None or len(v) == 6 else f"payload_inertia needs 6 numbers "
                                                                 f"(ixx, iyy, izz, ixy, ixz, iyz), got {v}"),
    Param("payload_at", NUMBERS, "A timed change of the sim's payload, sim time s: [T_PICK] (none before, "
          "picked up then) or [T_PICK, T_DROP] (also put down then); unset: carried from the start. "
          "~/payload messages replace it meanwhile.", range=(0.0, INF),
          check=lambda v: None if v is None or (len(v) in (1, 2) and v == sorted(v)) else
          f"payload_at needs T_PICK or T_PICK, T_DROP (increasing), got {v}"),
    Param("joint_limits", True, "Enforce the model's finite joint limits (MuJoCo limit constraints)."),
    Param("initial_positions", NUMBERS, "Start posture in model order; unset: mid-range where limited, else 0 "
          "(default_home, the trajectory's home)."),
    Param("reference_extrapolation", 0.1, "The reference is extrapolated from its stamp with its own "
          "velocity and acceleration for up to this long (s), then held.", range=(0.0, INF)),
    Param("max_lag", 0.05, "Behind its schedule by more than this (s), the sim slips (clock 'wall': skips "
          "wall time, stamps jump) or slows down (clock 'sim') instead of catching up.", range=(0.0, INF)),
    Param("clock", "wall", "wall: stamps follow the ROS clock (sim time locked to it, slips counted); sim: "
          "stamps are the sim's own time (start + sim time), published on 'clock' (rosgraph_msgs/Clock) for "
          "use_sim_time nodes, and a slow machine slows the sim down instead of making it jump.",
          choices=CLOCKS),
    Param("clock_rate", 200.0, "With clock 'sim': rate of 'clock' in sim time, Hz (rounded to a whole number of "
          "~1 ms loop passes, at most one per pass; each tick is a joint_states stamp when the rates divide). "
          "Every use_sim_time node takes each tick in Python: 1 kHz cost each ~5-10 % of a core.",
          range=(0.0, INF), low_open=True),
    Param("real_time_factor", 1.0, "Sim seconds per wall second the loop aims at.", range=(0.0, 10.0),
          low_open=True),
    Param("status_period", 1.0, "Period of /diagnostics, s.", range=(0.0, INF), low_open=True),
    WARN_PERIOD,
    replace(EXECUTOR, description="Executor: rclpy's EventsExecutor (spun with spin_once) or the "
            "SingleThreadedExecutor."),
    replace(RERUN, description="Stream q, q̇ and the applied effort (under sim/<joint>/…) and the 3D pose to "
            "Rerun: '' (off), 'spawn', 'connect', 'connect:<port>', 'connect:<url>' or 'save:<path.rrd>'."),
    replace(RERUN_MAX_RATE, description="Log at most this many joint states per second (of stamp time) to "
            "Rerun; 0 = every one."),
    RERUN_RECORDING_ID,
)))

# ---- trajectory_publisher -----------------------------------------------------------------------
_TRAJ_VECTOR = " One number for all joints or one per joint"
TRAJECTORY_PUBLISHER = Spec("trajectory_publisher", (
    MODEL,
    Param("rate", 200.0, "Publishing rate, Hz.", range=(0.1, 10000.0), read_only=True),
    Param("speed_scale", 1.0, "Time scale of the sinusoids (1: the base frequencies); settable at run time, "
          "the phase stays continuous.", range=(0.0, 100.0)),
    Param("ramp_time", 1.0, "Quintic fade-in of the amplitudes from the home posture, s.", range=(0.0, INF),
          read_only=True),
    Param("duration", 0.0, "Stop after this long, s (0: run until shut down).", range=(0.0, INF),
          read_only=True),
    Param("home", NUMBERS, "Home posture in model order (rad / m); unset: mid-range or 0.", read_only=True),
    Param("amplitude", NUMBERS, "Amplitude (rad / m)." + _TRAJ_VECTOR + "; unset: 0.5 rad, 0.1 m; clipped to "
          "90 % of the room to the nearer limit.", read_only=True),
    Param("frequency", NUMBERS, "Frequency at speed_scale 1, Hz." + _TRAJ_VECTOR + "; unset: 0.20, 0.26, ... "
          "0.50.", read_only=True),
    Param("phase", NUMBERS, "Phase, rad." + _TRAJ_VECTOR + "; unset: 0.", read_only=True),
    Param("excitation_file", "", "A Fourier excitation trajectory (YAML of python -m "
          "ledyn_ros.identify.excitation) to publish instead of the sinusoids, its joints matched by name "
          "to the model's; the sinusoid parameters and speed_scale do not apply then. Refused at start-up "
          "when it does not load, its joints are not the model's or it leaves the joint limits; empty: the "
          "sinusoids.", read_only=True),
))

# ---- recorder -----------------------------------------------------------------------------------
RECORDER = Spec("recorder", (
    Param("topics", STRINGS, "Topics to record (added to those given on the command line).", read_only=True),
    Param("bag_dir", "bags", "Folder the new bag folder is created in (--bag-dir).", read_only=True),
    Param("prefix", "ledyn", "Bag name prefix (--prefix): a plain name, no path separators.", read_only=True,
          check=_plain_name("prefix")),
    Param("chunk_size", 256 * 1024, "Close a chunk after this many bytes (--chunk-size).",
          range=(1024, 2**31 - 1), read_only=True),
    Param("chunk_seconds", 0.5, "Close a chunk after this many seconds: bounds the loss on SIGKILL "
          "(--chunk-seconds).", range=(0.01, 3600.0), read_only=True),
))

# ---- payload_estimator (issue 25; ledyn_ros/estimation/payload.py's EstimatorConfig) ----------
_ID = INVERSE_DYNAMICS.by_name
PAYLOAD_ESTIMATOR = Spec("payload_estimator", (
    replace(_ID["model"], description="Robot model, as inverse_dynamics takes it: a name from config/, a YAML "
            "or URDF path, or 'robot_description' (the robot_description parameter, else the topic)."),
    replace(_ID["robot_description"], description="URDF text used when model is 'robot_description' (at most "
            "10 MB); empty: wait for the robot_description topic (std_msgs/String, transient-local).",
            read_only=True),
    replace(_ID["root_link"], description="URDF models: the link the robot is fixed to; empty: the URDF's root."),
    replace(_ID["tip_link"], description="URDF models: the last link of the chain (root_link to tip_link); "
            "moving joints off it are held at 0. Empty: the whole tree below root_link."),
    _ID["gravity"], _ID["inertia_tolerance"], _ID["joint_names"],
    Param("frame", "", "The frame the payload is estimated and published in (header.frame_id): one fixed to "
          "the last moving link (a URDF tool frame, or a YAML model's last link / its hand frame); empty: "
          "the last moving link's own frame.", read_only=True),
    Param("window", 21, "Samples of the centred quadratic fit of q̇ that gives q̈ (odd): the estimate runs "
          "window // 2 samples behind.", range=(3, 1001), read_only=True,
          check=lambda v: None if v % 2 else f"window must be odd, got {v}"),
    Param("block", 100, "Samples evaluated together (vectorised; at 1 kHz 0.1 s): a further delay of up to "
          "this many samples.", range=(1, 10000), read_only=True),
    Param("max_gap", 0.1, "A gap between joint_states stamps longer than this (s) restarts the q̈ window.",
          range=(0.0, 3600.0), low_open=True, read_only=True),
    Param("clock_reset_step", 1.0, "A stamp at least this much (s) before the last is a clock reset (the "
          "window restarts, counted as clock_reset); smaller steps back are rejected (stamp_backwards). "
          "0 = never.", range=(0.0, 1e6), read_only=True),
    Param("forgetting_time", 10.0, "Time constant of the least squares' exponential forgetting, s.",
          range=(0.0, 1e6), low_open=True, read_only=True),
    Param("min_mass", 0.1, "A converged estimate lighter than this (kg) is no payload: the hand is empty "
          "(mass 0 published). A payload held is let go below half of it, or on a detected change.",
          range=(0.0, 1e4), read_only=True),
    Param("sigma_mass", 0.005, "Converged once σ of the mass is at most max(sigma_mass, sigma_mass_rel · "
          "mass), kg ...", range=(0.0, 1e4), low_open=True, read_only=True),
    Param("sigma_mass_rel", 0.004, "... (relative part) ...", range=(0.0, 1.0), read_only=True),
    Param("sigma_com", 0.002, "... and, with a payload, σ of each COM coordinate at most max(sigma_com, "
          "sigma_moment / mass), m ...", range=(0.0, 10.0), low_open=True, read_only=True),
    Param("sigma_moment", 0.001, "... (a light payload's COM matters as mass · COM), kg·m.", range=(0.0, 10.0),
          low_open=True, read_only=True),
    Param("settle_time", 0.5, "Converged this long (s) before an estimate is published.",
          range=(0.0, 3600.0), read_only=True),
    Param("republish_mass", 0.02, "A held payload is published again when its mass moves by more than this "
          "fraction (and 3 σ) ...", range=(0.0, 10.0), read_only=True),
    Param("republish_com", 0.005, "... or its COM by more than this (m, and 3 σ).", range=(0.0, 10.0),
          read_only=True),
    Param("cusum_drift", 3.0, "Change detection (CUSUM of the residual energy normalised by its predicted "
          "variance, 1 without change): a change must raise it above 1 + cusum_drift ...",
          range=(0.0, 1e6), read_only=True),
    Param("cusum_threshold", 150.0, "... and the excess sum to this for an alarm ...",
          range=(0.0, 1e9), low_open=True, read_only=True),
    Param("confirm_time", 1.5, "... which is a change (a pick-up or put-down) only if, within this (s), a fresh "
          "fit from the alarm on predicts the residual with a quarter of the energy over 0.3 s and holds "
          "another payload ...", range=(0.3, 3600.0), read_only=True),
    Param("change_mass", 0.05, "... its mass apart by more than this (kg, and 3 σ) ...", range=(0.0, 1e4),
          low_open=True, read_only=True),
    Param("change_moment", 0.01, "... or its mass · COM by more than this (kg·m, and 3 σ); else the alarm is "
          "dismissed.", range=(0.0, 1e3), low_open=True, read_only=True),
    Param("inertia_radius", 0.03, "The published inertia is shrunk, where the motion does not determine it, "
          "toward a point mass at the COM, with a prior σ of mass · this² (m; 0: not shrunk).",
          range=(0.0, 10.0), read_only=True),
    Param("noise_floor", 0.01, "The least residual σ of a joint taken, N·m.", range=(0.0, 1e6), low_open=True,
          read_only=True),
    Param("joint_states_depth", qos.JOINT_STATES_DEPTH, "History depth of the joint_states reader (sensor-data "
          "QoS).", range=(1, 10000), read_only=True),
    Param("diagnostics_period", 1.0, "Period of the /diagnostics status, s.", range=(0.05, 60.0),
          read_only=True),
    WARN_PERIOD,
    EXECUTOR,
))

SPECS = {s.node: s for s in (INVERSE_DYNAMICS, SIM_ARM, TRAJECTORY_PUBLISHER, RECORDER, PAYLOAD_ESTIMATOR)}

# ---- the tables in the docs ---------------------------------------------------------------------
# <!-- parameters NODE [brief] --> ... <!-- end parameters -->: the table of SPECS[NODE] in between
BLOCK = re.compile(r"(<!-- parameters (\w+)( brief)? -->\n)(.*?)(<!-- end parameters -->)", re.S)


def update_doc_blocks(text: str) -> str:
    """``text`` with every parameter block holding its node's table as the specs render it now."""
    def render(m):
        return m.group(1) + SPECS[m.group(2)].markdown(brief=bool(m.group(3))) + "\n" + m.group(5)
    return BLOCK.sub(render, text)


def doc_blocks(text: str) -> list[tuple[str, bool]]:
    """The (node, brief) of every parameter block in ``text``."""
    return [(m.group(2), bool(m.group(3))) for m in BLOCK.finditer(text)]


def main(argv=None) -> int:
    """Rewrite the parameter tables of the given Markdown files from the specs."""
    paths = list(sys.argv[1:] if argv is None else argv)
    if not paths:
        print("usage: python -m ledyn_ros.ros.params FILE.md...", file=sys.stderr)
        return 2
    for path in paths:
        with open(path, encoding="utf-8") as f:
            old = f.read()
        new = update_doc_blocks(old)
        if new != old:
            with open(path, "w", encoding="utf-8") as f:
                f.write(new)
            print(f"{path}: parameter tables rewritten")
    return 0


if __name__ == "__main__":
    sys.exit(main())
