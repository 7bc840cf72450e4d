"""Issue 24, item 7: the sim_arm node simulates its own description (its ``model``, the *truth*, which
may differ from the node's), with the description's ``<dynamics>`` as MuJoCo's joint damping and
frictionloss unless the parameters say otherwise."""
import numpy as np
import pytest
import rclpy
from rclpy.parameter import Parameter

from ledyn_ros.ros.sim_arm_node import SimArmNode
from test_pipeline_session import FC, FV, puma_friction_urdf

# method "thread": once a node's DDS participant hung in its deletion (rclpy destroy_node, the GIL held),
# where the signal method never fires; this way the test fails (its worker restarted) instead of hanging
pytestmark = pytest.mark.timeout(120, method="thread")


@pytest.fixture(scope="module")
def ros():
    rclpy.init()
    yield
    rclpy.try_shutdown()


def sim_node(**params):
    node = SimArmNode(parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    mj = node.arm.sim.mj
    adr = node.arm.sim.dof_adr
    out = (mj.dof_damping[adr].tolist(), mj.dof_frictionloss[adr].tolist(), mj.dof_armature[adr].tolist())
    node.destroy_node()
    return out


def test_the_truths_dynamics_become_mujocos_joint_friction(ros, tmp_path):
    urdf = tmp_path / "truth.urdf"
    urdf.write_text(puma_friction_urdf())
    damping, friction, armature = sim_node(model=str(urdf))
    assert damping == list(FV) and friction == list(FC) and armature == [0.0] * 6
    # given parameters win over the description
    damping, friction, _ = sim_node(model=str(urdf), damping=[0.25], frictionloss=[0.0, 0.1, 0.2, 0.3, 0.4, 0.5])
    assert damping == [0.25] * 6 and friction == [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
    # a description without <dynamics>: none, as before
    damping, friction, _ = sim_node(model="puma560")
    assert damping == [0.0] * 6 and friction == [0.0] * 6
