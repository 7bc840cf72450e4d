"""Issue 24, item 7: the node's ``~/friction`` (f_v·q̇ + f_c·sign(q̇) of the model's ``<dynamics>``)
over real rclpy: the core's ``RobotModel.friction_torque`` bit for bit, added to ``~/effort_command``
when ``command_terms`` names it, never in ``~/total``; recorded in the node's bag, which the offline
replay gives back bit for bit and the run tables (``ledyn_tables``) still read."""
import numpy as np
import pytest
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from ledyn_ros.analysis import cli
from ledyn_ros.analysis.session_replay import replay
from ledyn_ros.bags.stamps import stamp_ns
from ledyn_ros.dynamics import load_model
from ledyn_ros.ros import qos
from node_support import check_outputs, live_node, stamp_origin
from test_pipeline_session import puma_friction_urdf

pytestmark = pytest.mark.timeout(300)
MS = 1_000_000


def test_friction_is_the_cores_and_joins_the_command_and_the_bag(tmp_path, rng, capsys):
    urdf = tmp_path / "puma_friction.urdf"
    urdf.write_text(puma_friction_urdf())
    model = load_model(str(urdf))                     # what the node loads, from the same file
    assert model.has_friction
    names = list(model.joint_names)
    bag_dir = tmp_path / "bags"
    with live_node(names, stamp_origin(), "-p", f"model:={urdf}", "-p", "command_terms:=[coriolis, gravity, friction]",
                   "-p", "record:=true", "-p", f"bag_dir:={bag_dir}") as (proc, client, stamps):
        got, prev_qd = [], np.zeros(6)               # the warm-up's states were at rest
        sub = client.node.create_subscription(JointState, f"{client.prefix}/friction", got.append, qos.OUTPUT)
        assert client.spin_until(lambda: sub.get_publisher_count() >= 1), "no ~/friction publisher"
        t = stamps.next(10 * MS)                       # until the node's writer sees our reader
        while True:
            client.publish_js(names, np.zeros(6), np.zeros(6), t)
            if client.spin_until(lambda: any(stamp_ns(m.header.stamp) == t for m in got), 0.3):
                break
            t = stamps.next(10 * MS)
        for k in range(8):
            q, qd = rng.uniform(-1.5, 1.5, 6), rng.uniform(-2.0, 2.0, 6)
            if k == 2:
                qd[[0, 3]] = 0.0                       # at rest: no Coulomb term
            t = stamps.next(10 * MS)
            client.publish_js(names, q, qd, t)
            outs = client.wait_outputs(t)
            assert client.spin_until(lambda: any(stamp_ns(m.header.stamp) == t for m in got))
            (fr,) = [m for m in got if stamp_ns(m.header.stamp) == t]
            assert list(fr.name) == names and len(fr.position) == 0 and len(fr.velocity) == 0
            want = model.friction_torque(qd)
            assert list(fr.effort) == want.tolist()                    # bit for bit, the core's
            if k == 2:
                assert fr.effort[0] == 0.0 and fr.effort[3] == 0.0
            # ~/total and the split stay eq. (2)'s F, the core's split (no friction): q̈ differenced
            qdd = (qd - prev_qd) / (10 * MS * 1e-9)
            minus = Float64MultiArray(layout=outs["effort_command"].layout,
                                      data=(np.asarray(outs["effort_command"].data) - want).tolist())
            check_outputs({**outs, "effort_command": minus}, model, q, qd, qdd, names)
            # effort_command = C + G + friction, of the floats the node published
            cmd = list(outs["effort_command"].data)
            c, g = outs["coriolis"].effort, outs["gravity"].effort
            assert cmd == [(a + b) + f for a, b, f in zip(c, g, want.tolist())]
            assert np.max(np.abs(want)) > 0.1
            prev_qd = qd
        rc, _ = proc.stop()
        assert rc == 0, proc.log()
    (bag,) = list(bag_dir.iterdir())
    r = replay(bag)
    assert len(r.recorded["friction"]) == r.samples > 8
    assert r.outputs["friction"] == r.recorded["friction"] and r.mismatches() == {}
    # the run tables read a node bag with ~/friction as before (it is neither a part nor a state)
    out = tmp_path / "tables"
    rc = cli.main([str(bag), "--no-progress", "--no-figures", "--out", str(out)])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert any(p.name.startswith("binned_") for p in out.iterdir())

