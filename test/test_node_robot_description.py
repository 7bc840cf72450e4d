"""Issue 6, node side: `model: robot_description` takes the arm from a URDF, on the robot_description
topic (transient-local) or parameter. A URDF that fails to load is reported with the loader's message
(log and diagnostics) and the node keeps its previous model, or keeps waiting for one.
"""
import subprocess
import textwrap
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticStatus
from std_msgs.msg import String

from ledyn_ros.dynamics import load_model
from ledyn_ros.dynamics.urdf_export import hand_frame_name, to_urdf
from node_support import (NODE_CMD, ROOT, Client, NodeProcess, Stamps, check_outputs, init_rclpy,
                               shutdown_rclpy, stamp_origin, unique_ns)

pytestmark = pytest.mark.timeout(300)

STANFORD_URDF = to_urdf(load_model("stanford"))
PUMA_URDF = to_urdf(load_model("puma560"))
# a moving link without <inertial>: the loader must refuse it and name the link
NO_INERTIAL_URDF = STANFORD_URDF.replace(
    STANFORD_URDF[STANFORD_URDF.index("<inertial>", STANFORD_URDF.index('<link name="link_3">')):
                  STANFORD_URDF.index("</inertial>", STANFORD_URDF.index('<link name="link_3">')) + 11], "")


@pytest.fixture(scope="module")
def ros():
    init_rclpy()
    yield
    shutdown_rclpy()


def publish_description(client, urdf):
    client.pub_description.publish(String(data=urdf))


def answer_matches(client, stamps, model, rng):
    names = model.joint_names
    client.warm_up(lambda t: client.publish_js(names, np.zeros(6), np.zeros(6), t), stamps)
    q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
    t = stamps.fresh()
    client.publish_js(names, q, qd, t)
    check_outputs(client.wait_outputs(t), model, q, qd, np.zeros(6), names)


def test_model_from_the_robot_description_topic(ros, rng):
    assert "link_3" in NO_INERTIAL_URDF and NO_INERTIAL_URDF.count("<inertial>") == 5
    ns = unique_ns()
    proc = NodeProcess("-p", "model:=robot_description", "-p", "diagnostics_period:=0.2", ns=ns)
    client = Client(ns)
    stamps = Stamps(stamp_origin())
    try:
        client.wait_connected(proc, inputs=("js", "payload", "description"))
        # no model yet: ERROR in diagnostics, states rejected as no_model, nothing published
        values = client.wait_diag(lambda v: True)
        assert values["_level"] == DiagnosticStatus.ERROR and values["model"] == "(none)"
        names = load_model("stanford").joint_names

        def no_model_counted():
            client.publish_js(names, np.zeros(6), np.zeros(6), stamps.fresh())
            return int(client.diag_values().get("rejected.no_model", 0)) >= 1
        assert client.spin_until(no_model_counted, 30)
        assert not client.got["total"]

        # a URDF that does not load: reported with the loader's message, still waiting
        publish_description(client, NO_INERTIAL_URDF)
        values = client.wait_diag(lambda v: "link_3" in v["model_error"])
        assert values["_level"] == DiagnosticStatus.ERROR and "inertial" in values["model_error"]
        assert "link_3" in proc.log()

        # a payload heard before any model is kept, and applied when the model comes
        from_urdf = load_model(STANFORD_URDF)
        I = np.diag([1e-3, 2e-3, 2e-3])
        client.publish_payload(0.8, (0.0, 0.0, 0.04), I, hand_frame_name(from_urdf))
        client.spin_for(0.5)
        assert float(client.wait_diag(lambda v: True)["payload_mass_kg"]) == 0.0    # no model, no payload yet

        # a good URDF: the node computes with it, exactly as the core does with the same URDF
        publish_description(client, STANFORD_URDF)
        client.wait_diag(lambda v: v["model"] == "stanford" and v["model_error"] == "none")
        assert float(client.diag_values()["payload_mass_kg"]) == 0.8
        loaded = from_urdf.with_payload(0.8, com=(0.0, 0.0, 0.04), inertia=I)
        answer_matches(client, stamps, loaded, rng)

        # a broken one later: reported, the previous model (and payload) kept
        publish_description(client, "<robot name='broken'")
        values = client.wait_diag(lambda v: "xml" in v["model_error"])
        assert values["model"] == "stanford" and values["_level"] == DiagnosticStatus.WARN
        answer_matches(client, stamps, loaded, rng)
        assert proc.alive()

        # another arm replaces it; the payload moves to the new hand (same frame name)
        publish_description(client, PUMA_URDF)
        client.wait_diag(lambda v: v["model"] == "puma560")
        puma = load_model(PUMA_URDF)
        answer_matches(client, stamps, puma.with_payload(0.8, com=(0.0, 0.0, 0.04), inertia=I), rng)
    finally:
        client.close()
        proc.close()


def test_model_from_the_robot_description_parameter(ros, rng, tmp_path):
    ns = unique_ns()
    params = tmp_path / "params.yaml"
    params.write_text(f"{ns}/inverse_dynamics:\n  ros__parameters:\n    model: robot_description\n"
                      f"    diagnostics_period: 0.2\n    robot_description: |\n"
                      + textwrap.indent(STANFORD_URDF, " " * 6) + "\n")
    proc = NodeProcess("--params-file", str(params), ns=ns)
    client = Client(ns)
    stamps = Stamps(stamp_origin())
    try:
        client.wait_connected(proc)
        answer_matches(client, stamps, load_model(STANFORD_URDF), rng)
        # a bad URDF set at run time is refused with the loader's message; the model stays
        (result,) = client.set_parameters(robot_description=NO_INERTIAL_URDF)
        assert not result.successful and "link_3" in result.reason, result.reason
        client.wait_diag(lambda v: "link_3" in v["model_error"])
        answer_matches(client, stamps, load_model(STANFORD_URDF), rng)
        # a good one is taken
        (result,) = client.set_parameters(robot_description=PUMA_URDF)
        assert result.successful, result.reason
        client.wait_diag(lambda v: v["model"] == "puma560")
        answer_matches(client, stamps, load_model(PUMA_URDF), rng)
    finally:
        client.close()
        proc.close()


def test_bad_robot_description_parameter_at_start_up(tmp_path):
    params = tmp_path / "params.yaml"
    params.write_text("/**:\n  ros__parameters:\n    model: robot_description\n    robot_description: |\n"
                      + textwrap.indent(NO_INERTIAL_URDF, " " * 6) + "\n")
    out = subprocess.run(NODE_CMD + ["--ros-args", "-r", f"__ns:={unique_ns()}", "--params-file", str(params)],
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode not in (0, None)
    assert "parameter 'robot_description'" in out.stderr and "link_3" in out.stderr, out.stderr
