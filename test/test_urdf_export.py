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
