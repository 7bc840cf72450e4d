"""The core reads a URDF's <dynamics damping friction> (viscous and Coulomb friction per joint):
``Joint.damping``/``Joint.friction``, ``RobotModel.friction_torque``; the split is unchanged."""
from __future__ import annotations

import numpy as np
import pytest

from ledyn_ros.dynamics import ModelError, inverse_dynamics, load_model
from ledyn_ros.dynamics.urdf_export import to_urdf

URDF = """<robot name="two">
  <link name="base"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="10" velocity="5"/>{d1}</joint>
  <link name="l1"><inertial><origin xyz="0.1 0 0"/><mass value="1"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
  <joint name="j2" type="revolute"><parent link="l1"/><child link="l2"/><origin xyz="0.3 0 0"/>
    <axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="10" velocity="5"/>{d2}</joint>
  <link name="l2"><inertial><origin xyz="0.1 0 0"/><mass value="0.5"/>
    <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/></inertial></link>
</robot>"""


def test_dynamics_are_read_and_give_the_friction_torque():
    m = load_model(URDF.format(d1='<dynamics damping="0.5" friction="1.25"/>', d2='<dynamics damping="0.1"/>'))
    assert [(j.damping, j.friction) for j in m.joints] == [(0.5, 1.25), (0.1, 0.0)]
    assert m.has_friction
    qd = np.array([[2.0, -1.0], [-0.5, 0.0]])
    assert np.allclose(m.friction_torque(qd), [[0.5 * 2 + 1.25, -0.1], [-0.25 - 1.25, 0.0]])
    assert np.allclose(m.friction_torque(qd[0]), [2.25, -0.1])
    with pytest.raises(ValueError, match="qd must have 2 entries"):
        m.friction_torque([1.0, 2.0, 3.0])
    # the split (eq. 2) does not include friction
    bare = load_model(URDF.format(d1="", d2=""))
    assert not bare.has_friction and np.array_equal(bare.friction_torque(qd), np.zeros((2, 2)))
    q = np.array([0.3, -0.2])
    assert np.array_equal(inverse_dynamics(m, q, qd[0], q), inverse_dynamics(bare, q, qd[0], q))
    # the export writes them back
    again = load_model(to_urdf(m))
    assert [(j.damping, j.friction) for j in again.joints] == [(0.5, 1.25), (0.1, 0.0)]
    assert "<dynamics" not in to_urdf(bare)


@pytest.mark.parametrize("d, message", [
    ('<dynamics damping="-1"/>', r"<dynamics damping> must be >= 0, got -1.0"),
    ('<dynamics friction="nan"/>', r"<dynamics friction=\"nan\"> must be 1 finite number"),
    ('<dynamics damping="1"/><dynamics damping="2"/>', r"more than one <dynamics>"),
])
def test_bad_dynamics_are_refused_naming_the_joint(d, message):
    with pytest.raises(ModelError, match=message) as ei:
        load_model(URDF.format(d1="", d2=d))
    assert "j2" in str(ei.value)


def test_dh_models_have_no_friction():
    m = load_model("puma560")
    assert not m.has_friction and m.friction_torque(np.ones(6)).tolist() == [0.0] * 6
