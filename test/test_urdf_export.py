"""The URDF export: what other tools load, and the ledyn_urdf console script."""
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from ledyn_ros.dynamics import load_model
from ledyn_ros.dynamics.urdf_export import hand_frame_name, to_urdf


@pytest.mark.parametrize("arm", ["stanford", "puma560", "planar2"])
def test_urdf_structure(arm):
    model = load_model(arm)
    root = ET.fromstring(to_urdf(model))
    moving = [j for j in root.findall("joint") if j.get("type") != "fixed"]
    assert [j.get("name") for j in moving] == model.joint_names
    assert [j.get("type") for j in moving] == ["prismatic" if p else "revolute" for p in model.prismatic]
    masses = [float(l.find("inertial/mass").get("value")) for l in root.findall("link") if l.find("inertial") is not None]
    assert masses == pytest.approx([l.mass for l in model.links])
    assert root.find(f"link[@name='{hand_frame_name(model)}']") is not None


def test_urdf_excludes_payload():
    model = load_model("puma560")
    assert to_urdf(model.with_payload(2.0)) == to_urdf(model)


def test_cli_prints_urdf(tmp_path):
    r = subprocess.run([sys.executable, "-m", "ledyn_ros.dynamics.urdf_export", "stanford"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout == to_urdf(load_model("stanford"))
    out = tmp_path / "p.urdf"
    r = subprocess.run([sys.executable, "-m", "ledyn_ros.dynamics.urdf_export", "puma560", "-o", str(out)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and out.read_text() == to_urdf(load_model("puma560"))


def test_cli_unknown_model():
    r = subprocess.run([sys.executable, "-m", "ledyn_ros.dynamics.urdf_export", "nosuch"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "unknown model" in r.stderr


def test_names_that_would_clash_or_break_xml(tmp_path):
    """A link already called base_link, a source path with '--', a model name that is no identifier."""
    import dataclasses

    import pinocchio as pin

    from ledyn_ros.dynamics import split_torques
    from ledyn_ros.dynamics.model import Link

    m = load_model("planar2")
    links = (Link("base_link", m.links[0].mass, m.links[0].com, m.links[0].inertia),) + m.links[1:]
    m = dataclasses.replace(m, name="my arm (v2)", links=links, bare_links=links, source="/tmp/my--arm.yaml-")
    text = to_urdf(m)
    root = ET.fromstring(text)                                    # well formed
    names = [l.get("name") for l in root.findall("link")]
    assert len(names) == len(set(names)) and "base_link" in names
    pm = pin.buildModelFromXML(text)
    pm.gravity.linear[:] = m.gravity
    q, qd, qdd = np.array([0.3, -0.2]), np.array([1.0, 2.0]), np.array([0.5, 0.1])
    s = split_torques(m, q, qd, qdd)                              # kernel name sanitised
    np.testing.assert_allclose(s.total, pin.rnea(pm, pm.createData(), q, qd, qdd), rtol=1e-12, atol=1e-12)
