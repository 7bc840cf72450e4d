"""Issue 25: the payload estimator on a recorded stream: joint_states with effort written to an
MCAP bag by rosbags (what ``ros2 bag record /joint_states`` leaves), read back with the project's
bag reader (``ledyn_ros.bags.reader.BagStream``) and fed in file order. The estimate is the very one
the arrays give, the pick-up and put-down are found, and the bag's messages with a broken effort
field are counted, not used."""
from __future__ import annotations

import numpy as np

import payload_streams as ps
import robot_bags as rb
from ledyn_ros.bags.reader import BagStream
from ledyn_ros.bags.stamps import stamp_ns
from ledyn_ros.dynamics import load_model
from ledyn_ros.estimation.payload import IDLE, PayloadEstimator

MODEL = load_model("stanford")


def test_a_recorded_pick_and_place_gives_the_estimate_the_arrays_give(tmp_path):
    t, q, qd, tau, _ = ps.pick_and_place(MODEL, 1.5, 6.0, 10.0, 6.0, noise=0.2, seed=4)
    names = MODEL.joint_names
    effort = tau.copy()
    bad = np.arange(500, len(t), 1999)
    msgs = list(rb.joint_states_messages("mcap", names, t, q, qd, effort))
    for k in bad:                                             # a field the sensor lost: no effort
        msgs[k] = ("/joint_states", "sensor_msgs/msg/JointState", rb.joint_state(rb.ROS2, t[k], names, q[k], qd[k]),
                   int(t[k]) + 200_000)
    bag = rb.write_bag(tmp_path / "pick_and_place", "mcap", msgs)
    from_bag, from_arrays = PayloadEstimator(MODEL), PayloadEstimator(MODEL)
    stream = BagStream(bag)
    got = []
    for m in stream.messages(topics={"/joint_states"}):
        js = stream.decode(m)
        e = from_bag.feed(stamp_ns(js.header.stamp), tuple(js.name), js.position, js.velocity, js.effort)
        if e is not None:
            got.append(e)
    skip = set(bad.tolist())
    want = []
    for k in range(len(t)):
        e = from_arrays.feed(int(t[k]), tuple(names), q[k], qd[k], tau[k] if k not in skip else [])
        if e is not None:
            want.append(e)
    assert stream.report.messages == len(t)
    assert from_bag.counts["empty_effort"] == len(bad) == from_arrays.counts["empty_effort"]
    assert np.array_equal(from_bag.theta, from_arrays.theta) and len(got) == len(want) >= 3
    assert [round(e.mass, 1) for e in got][0] == 0.0 and got[-1].empty and from_bag.state == IDLE
    held = [e for e in got if not e.empty]
    assert held and all(abs(e.mass - 1.5) <= 0.03 and np.abs(e.com - ps.COM).max() <= 0.01 for e in held)
    assert len(from_bag.detections) == 2
