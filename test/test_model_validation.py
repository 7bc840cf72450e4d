"""Every validation error names the file, the link and the field."""
from pathlib import Path

import numpy as np
import pytest
import yaml

from ledyn_ros.dynamics import (LedynError, ModelError, PayloadError, StateError, load_model, model_from_dict,
                                split_torques)

CONFIG = Path(__file__).resolve().parents[1] / "config"


def base():
    return yaml.safe_load((CONFIG / "puma560.yaml").read_text())


def write(tmp_path, data):
    p = tmp_path / "arm.yaml"
    p.write_text(yaml.safe_dump(data))
    return p


def expect_error(tmp_path, data, *needles):
    p = write(tmp_path, data)
    with pytest.raises(ModelError) as ei:
        load_model(p)
    msg = str(ei.value)
    assert str(p) in msg
    for n in needles:
        assert n in msg, msg
    return ei.value


def test_loads_by_name_and_by_path():
    a = load_model("puma560")
    b = load_model(CONFIG / "puma560.yaml")
    c = load_model(str(CONFIG / "puma560.yaml"))
    assert a.joint_names == b.joint_names == c.joint_names
    assert a.n == 6 and a.joint_names[0] == "joint_1"
    np.testing.assert_array_equal(a.J, b.J)


def test_available_models_are_models_only():
    from ledyn_ros.dynamics import available_models
    names = available_models()
    assert {"puma560", "stanford", "planar2"} <= set(names)
    for n in names:
        assert load_model(n).n >= 1


def test_unknown_model_name_lists_available():
    with pytest.raises(ModelError) as ei:
        load_model("no_such_arm")
    assert "no_such_arm" in str(ei.value) and "puma560" in str(ei.value)


def test_missing_file():
    with pytest.raises(ModelError, match="no such model file"):
        load_model("/nonexistent/arm.yaml")


def test_invalid_yaml(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("name: [unclosed\n")
    with pytest.raises(ModelError, match="not valid YAML"):
        load_model(p)


def test_missing_top_key(tmp_path):
    d = base()
    del d["dh_convention"]
    e = expect_error(tmp_path, d, "dh_convention", "missing")
    assert e.field == "dh_convention"


def test_unknown_top_key(tmp_path):
    d = base()
    d["colour"] = "orange"
    expect_error(tmp_path, d, "colour", "unknown key")


def test_unknown_dh_convention(tmp_path):
    d = base()
    d["dh_convention"] = "sideways"
    expect_error(tmp_path, d, "dh_convention", "sideways")


def test_unknown_joint_type(tmp_path):
    d = base()
    d["joints"][2]["type"] = "spherical"
    e = expect_error(tmp_path, d, "joint_3", "field 'type'", "spherical")
    assert e.link == "joint_3"


def test_missing_link_key(tmp_path):
    d = base()
    del d["joints"][1]["link"]["com"]
    expect_error(tmp_path, d, "link_2", "com", "missing")


def test_unknown_link_key(tmp_path):
    d = base()
    d["joints"][1]["link"]["colour"] = "red"
    expect_error(tmp_path, d, "colour", "unknown key")


def test_wrong_array_lengths(tmp_path):
    d = base()
    d["joints"][3]["link"]["com"] = [0.0, 0.1]
    expect_error(tmp_path, d, "link_4", "field 'com'")
    d = base()
    d["joints"][3]["link"]["inertia"] = [1.0, 2.0, 3.0, 4.0]
    expect_error(tmp_path, d, "link_4", "field 'inertia'", "3, 6 or 3x3")
    d = base()
    d["gravity"] = [0.0, -9.81]
    expect_error(tmp_path, d, "gravity")


@pytest.mark.parametrize("where", ["mass", "com", "d"])
def test_non_finite_numbers(tmp_path, where):
    d = base()
    if where == "mass":
        d["joints"][1]["link"]["mass"] = float("nan")
    elif where == "com":
        d["joints"][1]["link"]["com"] = [0.0, float("inf"), 0.0]
    else:
        d["joints"][1]["d"] = float("inf")
    expect_error(tmp_path, d, f"field '{where}'", "finite")


def test_non_number(tmp_path):
    d = base()
    d["joints"][1]["a"] = "long"
    expect_error(tmp_path, d, "field 'a'", "number")


def test_negative_mass(tmp_path):
    d = base()
    d["joints"][4]["link"]["mass"] = -0.34
    expect_error(tmp_path, d, "link_5", "field 'mass'", ">= 0")


def test_asymmetric_inertia(tmp_path):
    d = base()
    d["joints"][1]["link"]["inertia"] = [[0.13, 0.01, 0], [0.02, 0.524, 0], [0, 0, 0.539]]
    expect_error(tmp_path, d, "link_2", "field 'inertia'", "symmetric")


def test_not_positive_semidefinite(tmp_path):
    d = base()
    d["joints"][1]["link"]["inertia"] = [0.13, -0.524, 0.539]
    expect_error(tmp_path, d, "link_2", "field 'inertia'", "positive semi-definite")


def test_triangle_inequality(tmp_path):
    """The Corke-transcription PUMA link 3 (0.066, 0.086, 0.0125) is no physical body."""
    d = base()
    d["joints"][2]["link"]["inertia"] = [0.066, 0.086, 0.0125]
    expect_error(tmp_path, d, "link_3", "field 'inertia'", "triangle inequality")


def test_empty_joints(tmp_path):
    d = base()
    d["joints"] = []
    expect_error(tmp_path, d, "joints")


def test_duplicate_joint_names():
    d = base()
    d["joints"][1]["name"] = "joint_1"
    with pytest.raises(ModelError, match="unique"):
        model_from_dict(d)


def test_errors_are_value_errors():
    assert issubclass(ModelError, LedynError) and issubclass(LedynError, ValueError)


# ---- payloads -------------------------------------------------------------------------------

@pytest.mark.parametrize("kwargs, field", [
    (dict(mass=-1.0), "mass"),
    (dict(mass=float("nan")), "mass"),
    (dict(mass=1.0, com=(0.0, float("inf"), 0.0)), "com"),
    (dict(mass=1.0, com=(0.0, 0.0)), "com"),
    (dict(mass=1.0, inertia=np.diag([1.0, 1.0, 3.0])), "inertia"),          # triangle inequality
    (dict(mass=1.0, inertia=-np.eye(3)), "inertia"),                        # not PSD
    (dict(mass=1.0, inertia=[[1, 0.5, 0], [0, 1, 0], [0, 0, 1]]), "inertia"),   # not symmetric
    (dict(mass=1.0, inertia=np.full((3, 3), np.nan)), "inertia"),
    (dict(mass=1.0, payload_model="magic"), "payload_model"),
    (dict(mass=1.0, com=(0, 0, 0.1), payload_model="paper"), "payload_model"),
])
def test_bad_payload_rejected_naming_field(kwargs, field):
    model = load_model("stanford")
    with pytest.raises(PayloadError) as ei:
        model.with_payload(**kwargs)
    assert ei.value.field == field
    assert f"payload {field}" in str(ei.value)


def test_zero_payload_is_the_bare_arm():
    model = load_model("stanford")
    assert model.with_payload(0.0).links == model.links
    assert model.with_payload(0.0).payload is None


def test_carrying_decides_the_payload_model_in_one_place():
    """A payload as a message gives it (mass, COM, inertia): "paper" (eq. 18) takes the mass alone,
    "rigid_body" all three; a zero mass is the bare arm itself."""
    model = load_model("stanford")
    com, inertia = (0.0, 0.01, 0.05), np.diag([1e-3, 2e-3, 2.5e-3])
    q = qd = qdd = np.linspace(0.3, 0.8, model.n)

    def total(m):
        return split_torques(m, q, qd, qdd).total
    paper = model.carrying("paper", 1.5, com=com, inertia=inertia)
    assert paper.payload.payload_model == "paper"
    np.testing.assert_array_equal(total(paper), total(model.with_payload(1.5, payload_model="paper")))
    rigid = model.carrying("rigid_body", 1.5, com=com, inertia=inertia)
    assert rigid.payload.payload_model == "rigid_body"
    np.testing.assert_array_equal(total(rigid), total(model.with_payload(
        1.5, com=com, inertia=inertia, payload_model="rigid_body")))
    assert np.abs(total(rigid) - total(paper)).max() > 1e-3
    assert model.carrying("paper", 0.0, com=com) is model
    assert rigid.carrying("rigid_body", 0.0).payload is None
    with pytest.raises(PayloadError) as ei:
        model.carrying("cloud", 1.0)
    assert ei.value.field == "payload_model" and "cloud" in str(ei.value)


# ---- states ---------------------------------------------------------------------------------

@pytest.mark.parametrize("field, value", [
    ("q", np.zeros(5)), ("qd", np.zeros((2, 7))), ("qdd", np.zeros((2, 3, 6))),
    ("q", np.array([0, 0, np.nan, 0, 0, 0.0])), ("qd", np.array([0, 0, 0, np.inf, 0, 0.0])),
    ("qdd", ["a"] * 6),
])
def test_bad_state_names_field(field, value):
    model = load_model("puma560")
    args = {"q": np.zeros(6), "qd": np.zeros(6), "qdd": np.zeros(6)}
    args[field] = value
    for method in ("ne", "le"):
        with pytest.raises(StateError) as ei:
            split_torques(model, method=method, **args)
        assert ei.value.field == field and str(ei.value).startswith(field)


def test_mismatched_state_shapes():
    model = load_model("puma560")
    with pytest.raises(StateError, match="same shape"):
        split_torques(model, np.zeros((3, 6)), np.zeros((4, 6)), np.zeros((3, 6)))


def test_unknown_method():
    with pytest.raises(ValueError, match="method"):
        split_torques(load_model("planar2"), [0, 0], [0, 0], [0, 0], method="rk4")


def test_lists_and_ints_accepted():
    model = load_model("planar2")
    a = split_torques(model, [0, 1], [1, 0], [0, 0])
    b = split_torques(model, np.array([0.0, 1.0]), np.array([1.0, 0.0]), np.zeros(2))
    np.testing.assert_array_equal(a.total, b.total)
