"""The parameter specs (ledyn_ros/ros/params.py): every node declares exactly its spec, checks values
through it, and the docs' parameter tables are the specs' rendering."""
from __future__ import annotations

import math
from pathlib import Path

import pytest
import rclpy
from rclpy.parameter import Parameter

from ledyn_ros.ros import params
from ledyn_ros.ros.params import INVERSE_DYNAMICS, NUMBERS, RECORDER, SIM_ARM, SPECS, TRAJECTORY_PUBLISHER, Param
from ledyn_ros.ros.runtime import StartupError

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "doc").glob("*.md"))]
# where each table must be: (file, node, brief)
EXPECTED_BLOCKS = {("doc/node.md", "inverse_dynamics", False), ("README.md", "inverse_dynamics", True),
                   ("doc/sim.md", "sim_arm", False), ("doc/sim.md", "trajectory_publisher", False),
                   ("doc/bags.md", "recorder", False), ("doc/payload.md", "payload_estimator", False)}


def test_every_parameter_has_a_description_and_every_number_a_range():
    assert any(p.kind == "integer" for p in INVERSE_DYNAMICS)       # joint_states_depth
    for spec in SPECS.values():
        for p in spec:
            d = p.descriptor()
            assert d.description, (spec.node, p.name)
            if p.kind in ("double", "integer"):
                assert p.range is not None, (spec.node, p.name)
                assert p.reason(p.default) is None, (spec.node, p.name)
                assert d.additional_constraints == p.range_text()
            if p.kind == "double":
                (r,) = d.floating_point_range
                assert r.from_value <= p.default <= r.to_value, p.name
            if p.kind == "integer":
                (r,) = d.integer_range
                assert r.from_value <= p.default <= r.to_value and r.step == 1, p.name
            assert d.dynamic_typing == (p.default is NUMBERS)


def test_checks_refuse_what_they_should():
    check = INVERSE_DYNAMICS.check
    assert check("command_terms", ["gravity", "gravity"]) and check("command_terms", [""])
    assert check("command_terms", []) is None              # empty: the default for the state source
    assert check("command_terms", ["gravity", "damping"]) and check("command_terms", ["gravity"]) is None
    assert check("command_terms", ["gravity", "friction"]) is None      # issue 24: ~/friction a term
    assert check("joint_names", ["a", "a"]) and check("joint_names", ["a", ""]) and check("joint_names", []) is None
    assert check("rerun", "somewhere") and check("rerun", "save:x.rrd") is None and check("rerun", "") is None
    assert check("state_source", "reference") is None and "one of" in check("state_source", "sideways")
    assert check("acceleration_cutoff_hz", -5.0) and check("acceleration_cutoff_hz", math.nan)
    assert check("acceleration_cutoff_hz", math.inf) and check("acceleration_cutoff_hz", 100000.0) is None
    assert check("not_a_parameter", 1) is None
    # an open lower bound, an unbounded upper one, numbers checked one by one
    assert SIM_ARM.check("timestep", 0.0) and SIM_ARM.check("timestep", 0.2) and SIM_ARM.check("timestep", 0.1) is None
    assert SIM_ARM.check("publish_rate", 1e9) is None and SIM_ARM.check("publish_rate", 0.0)
    assert SIM_ARM.check("kp", [1.0, -1.0]) and SIM_ARM.check("kp", [1.0, math.nan]) and SIM_ARM.check("kp", None) is None
    assert SIM_ARM.check("initial_positions", [-3.0]) is None
    assert SIM_ARM.check("real_time_factor", 10.0) is None and SIM_ARM.check("real_time_factor", 10.5)
    assert TRAJECTORY_PUBLISHER.check("speed_scale", -1.0) and TRAJECTORY_PUBLISHER.check("speed_scale", 3.0) is None
    assert RECORDER.check("chunk_size", 10) and RECORDER.check("chunk_seconds", 0.0)
    refused = INVERSE_DYNAMICS.refuse([Parameter("warn_period", value=1.0), Parameter("state_source", value="x")])
    assert refused is not None and not refused.successful and "state_source" in refused.reason
    assert INVERSE_DYNAMICS.refuse([Parameter("warn_period", value=1.0)]) is None


def test_numbers_are_one_or_many_floats():
    assert params.numbers("kp", None) is None and params.numbers("kp", 2) == [2.0]
    assert params.numbers("kp", [1, 2.5]) == [1.0, 2.5]
    for bad in (True, "x", [1.0, "a"]):
        with pytest.raises(StartupError, match="'kp'"):
            params.numbers("kp", bad)


def test_the_sim_spec_offers_mujocos_integrators():
    from ledyn_ros.sim.mjmodel import INTEGRATORS
    assert set(SIM_ARM["integrator"].choices) == set(INTEGRATORS)


def test_a_spec_refuses_a_name_twice():
    with pytest.raises(ValueError, match="twice"):
        params.Spec("x", [Param("a", 1.0, "a", range=(0, 2)), Param("a", 2.0, "b", range=(0, 2))])


# ---- each node declares exactly its spec ------------------------------------------------------
def _nodes():
    from ledyn_ros.ros.inverse_dynamics_node import InverseDynamicsNode
    from ledyn_ros.ros.payload_estimator_node import PayloadEstimatorNode
    from ledyn_ros.ros.recorder_node import RecorderNode
    from ledyn_ros.ros.sim_arm_node import SimArmNode
    from ledyn_ros.ros.trajectory_publisher import TrajectoryPublisher
    return {"inverse_dynamics": lambda **kw: InverseDynamicsNode(**kw),
            "sim_arm": lambda **kw: SimArmNode(**kw),
            "trajectory_publisher": lambda **kw: TrajectoryPublisher(**kw),
            "recorder": lambda **kw: RecorderNode(["joint_states"], {}, **kw),
            "payload_estimator": lambda **kw: PayloadEstimatorNode(**kw)}


@pytest.fixture(scope="module")
def ros_context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.mark.parametrize("node_name", sorted(SPECS))
def test_each_node_declares_its_spec_and_refuses_through_it(ros_context, node_name, tmp_path):
    spec = SPECS[node_name]
    make = _nodes()[node_name]
    extra = [Parameter("bag_dir", value=str(tmp_path))] if node_name == "recorder" else []
    node = make(context=ros_context, parameter_overrides=extra)
    try:
        declared = set(node.get_parameters_by_prefix("")) - {"use_sim_time", "start_type_description_service"}
        assert declared == set(spec.names())
        for p in spec:
            got = node.describe_parameter(p.name)
            want = p.descriptor()
            assert (got.description, got.read_only, got.additional_constraints) == \
                   (want.description, want.read_only, want.additional_constraints), p.name
            if p.default is not NUMBERS and p.kind != "strings":
                assert node.get_parameter(p.name).value == p.default or p.name == "bag_dir", p.name
    finally:
        if node_name == "recorder":
            node.rec.close()
        node.destroy_node()
    # a bad value stops start-up naming it (the first three are refused by the spec's own checks,
    # rclpy's type and range checks pass them)
    bad = {"inverse_dynamics": Parameter("rerun", value="nowhere"),
           "sim_arm": Parameter("timestep", value=0.0),
           "trajectory_publisher": Parameter("home", value="x"),
           "recorder": Parameter("chunk_size", value=10),
           "payload_estimator": Parameter("window", value=20)}[node_name]
    with pytest.raises(StartupError, match=f"parameter '{bad.name}'"):
        make(context=ros_context, parameter_overrides=extra + [bad])


# ---- the docs' tables ---------------------------------------------------------------------------
def test_doc_tables_are_the_specs_rendering():
    found = set()
    for path in DOCS:
        text = path.read_text(encoding="utf-8")
        rel = str(path.relative_to(ROOT))
        assert params.update_doc_blocks(text) == text, \
            f"{rel}: a parameter table differs from ledyn_ros/ros/params.py; rewrite it with " \
            f"`.venv/bin/python -m ledyn_ros.ros.params README.md doc/*.md`"
        found |= {(rel, node, brief) for node, brief in params.doc_blocks(text)}
    assert EXPECTED_BLOCKS <= found
    assert {node for _, node, brief in found if not brief} == set(SPECS)      # every node documented


def test_a_changed_spec_shows_in_the_doc_check(monkeypatch):
    text = (ROOT / "doc" / "sim.md").read_text(encoding="utf-8")
    changed = params.Spec("sim_arm", [p if p.name != "timestep" else Param("timestep", 2e-3, p.description,
                                                                           range=p.range, low_open=True)
                                      for p in SIM_ARM])
    monkeypatch.setitem(params.SPECS, "sim_arm", changed)
    new = params.update_doc_blocks(text)
    assert new != text and "| `timestep` | double | `0.002` |" in new


def test_the_rewrite_command_rewrites_only_blocks(tmp_path):
    doc = tmp_path / "x.md"
    doc.write_text("before\n<!-- parameters recorder -->\nstale\n<!-- end parameters -->\nafter\n", encoding="utf-8")
    assert params.main([str(doc)]) == 0
    text = doc.read_text(encoding="utf-8")
    assert text.startswith("before\n<!-- parameters recorder -->\n| parameter |") and text.endswith(
        "<!-- end parameters -->\nafter\n") and "stale" not in text and "`chunk_seconds`" in text


def test_the_default_command_never_sums_the_inertial_part_of_an_estimated_acceleration():
    from ledyn_ros.ros.params import command_terms
    assert INVERSE_DYNAMICS["command_terms"].default == params.STRINGS                   # empty by default
    assert command_terms("joint_states", ()) == ("coriolis", "gravity")
    assert command_terms("reference", ()) == ("inertial", "coriolis", "gravity")
    assert command_terms("joint_states", ("inertial", "gravity")) == ("inertial", "gravity")   # asked for


def test_a_whole_number_for_a_double_says_how_to_write_it(ros_context):
    """``-p diagnostics_period:=60`` is an integer to rclpy, which refuses it for a double: start-up
    stops naming the parameter and what to write instead; other type mistakes get no such hint."""
    make = _nodes()["inverse_dynamics"]
    with pytest.raises(StartupError, match=r"parameter 'diagnostics_period': .*INTEGER.*"
                                           r"\(a double is written with a decimal point: diagnostics_period:=60\.0\)"):
        make(context=ros_context, parameter_overrides=[Parameter("diagnostics_period", value=60)])
    with pytest.raises(StartupError, match="parameter 'diagnostics_period'") as info:
        make(context=ros_context, parameter_overrides=[Parameter("diagnostics_period", value="sixty")])
    assert "decimal point" not in str(info.value)
