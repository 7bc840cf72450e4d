"""A bounded fuzz of the live node: a few thousand bad messages of known kinds on every input,
interleaved with good states. Every good state is answered with the core's torques, nothing the
node publishes is NaN or inf, and every bad message is counted under its reason.
"""
import collections

import numpy as np
import pytest
from rclpy.serialization import serialize_message
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from ledyn_ros.dynamics import load_model
from ledyn_ros.ros.conversions import time_msg
from node_support import JS_OUTPUTS, REFERENCE_COMMAND, check_outputs, live_node, stamp_origin

pytestmark = pytest.mark.timeout(300)

MODEL = load_model("puma560")
NAMES = MODEL.joint_names
FRAME = MODEL.links[-1].name
SEC = 1_000_000_000


def bad_joint_state(client, rng, kind: str, t: int):
    """A joint_states message (or bytes) that the node must reject for ``kind``."""
    q, qd = rng.uniform(-3, 3, 6), rng.uniform(-3, 3, 6)
    names = list(NAMES)
    if kind == "foreign_joints":               # only joints the model lacks: ignored (no reason, no answer)
        names = ["x" + "".join(rng.choice(list("abc\u00e9\u4e2d"), 5)) + str(j) for j in range(6)]
    elif kind == "missing_joint":              # no names at all (some of the model's make a part now)
        names, q, qd = [], q[:0], qd[:0]
    elif kind == "duplicate_joint":
        names.append(names[rng.integers(6)])
        q, qd = np.append(q, 0.0), np.append(qd, 0.0)
    elif kind == "length_mismatch":
        q = q[:int(rng.integers(1, 6))] if rng.random() < 0.5 else np.append(q, rng.uniform(-1, 1, 3))
    elif kind == "non_finite":
        arr = q if rng.random() < 0.5 else qd
        arr[rng.integers(6)] = rng.choice([np.nan, np.inf, -np.inf])
    elif kind == "non_finite_overflow":        # finite input, torques that overflow
        qd = np.full(6, 1e200) * rng.choice([-1.0, 1.0], 6)
    elif kind == "stamp_future":
        t = int(rng.integers(2**31 - 10**6, 2**31 - 1)) * SEC
    elif kind == "stamp_range":
        m = client.js_msg(names, q, qd, t)
        m.header.stamp.nanosec = int(rng.integers(10**9, 2**32))
        return m
    elif kind == "malformed":
        raw = bytes(serialize_message(client.js_msg(names, q, qd, t)))
        # Fast DDS drops samples of less than 4 bytes and some that start with no CDR header it knows
        # (test_node_bad_input sends such), and pads a sample to 4 bytes with zeros: a cut in the
        # last 12 bytes (the last velocity and the empty effort's count) can come out whole
        if rng.random() < 0.5:
            return raw[:int(rng.integers(4, len(raw) - 12))]            # cut short
        return garbage(rng)
    return client.js_msg(names, q, qd, t)


def garbage(rng) -> bytes:
    """A CDR little-endian header and random bytes (that no message of these types is)."""
    return b"\x00\x01\x00\x00" + rng.bytes(int(rng.integers(0, 300)))


# positions only and parts are input now (test_node_joint_states): not among the bad kinds; a part
# among bad messages would be given up as stale_joint by whichever state comes next
JS_KINDS = ["foreign_joints", "missing_joint", "duplicate_joint", "length_mismatch",
            "non_finite", "non_finite_overflow", "stamp_future", "stamp_range", "malformed"]
REASON = {"non_finite_overflow": "non_finite"}
NOT_REFUSED = {"foreign_joints"}


def outputs_finite(client) -> bool:
    return all(np.all(np.isfinite(np.asarray(m.effort))) for name in JS_OUTPUTS if name != "coriolis_error"
               for m in client.got[name]) and \
        all(np.all(np.isfinite(np.asarray(m.data))) for m in client.got["effort_command"])


def test_fuzz_every_input(rng):
    with live_node(NAMES, stamp_origin()) as (proc, client, stamps):
        start = client.wait_diag(lambda v: True)
        sent = collections.Counter()
        good = 0
        for i in range(1500):
            if i % 12 == 11:                       # a good state, answered with the core's torques
                q, qd = rng.uniform(-1, 1, 6), rng.uniform(-1, 1, 6)
                t = stamps.fresh()
                client.publish_js(NAMES, q, qd, t)
                check_outputs(client.wait_outputs(t), MODEL, q, qd, np.zeros(6), NAMES)
                good += 1
                continue
            kind = JS_KINDS[rng.integers(len(JS_KINDS))]
            msg = bad_joint_state(client, rng, kind, stamps.next(1_000_000))
            client.pub_js.publish(msg)
            if kind not in NOT_REFUSED:
                sent[REASON.get(kind, kind)] += 1
            client.spin_for(0.0005)
        # stamps backwards (by less than clock_reset_step, fewer than clock_reset_after in a row)
        last = stamps.fresh()
        client.publish_js(NAMES, np.zeros(6), np.zeros(6), last)
        client.wait_outputs(last)
        for k in range(5):
            client.publish_js(NAMES, np.zeros(6), np.zeros(6), last - (5 - k) * 1000)
            sent["stamp_backwards"] += 1
        # payloads: bad values and garbage bytes (reliable, depth 1: one at a time)
        bad_payloads = [("payload_mass", dict(mass=-1.0)), ("payload_non_finite", dict(mass=float("nan"))),
                        ("payload_frame", dict(mass=1.0, frame="world")),
                        ("payload_inertia", dict(mass=1.0, inertia=np.diag([1.0, 1.0, 5.0])))]
        received = int(start["received.payload"])
        for k in range(12):
            reason, kw = bad_payloads[k % len(bad_payloads)]
            kw = dict(kw)
            if k % 3 == 2:
                client.pub_payload.publish(garbage(rng))
                reason = "malformed"
            else:
                client.publish_payload(frame=kw.pop("frame", FRAME), **kw)
            sent[reason] += 1
            received += 1
            client.wait_diag(lambda v: int(v["received.payload"]) >= received)
        # references: state_source reference, bad ones between good ones
        assert client.set_parameters(state_source="reference")[0].successful
        zero = np.zeros(6)
        client.warm_up(lambda t: client.publish_ref(NAMES, zero, zero, zero, t), stamps)
        for i in range(300):
            q, qd, qdd = (rng.uniform(-1, 1, 6) for _ in range(3))
            t = stamps.next(1_000_000)
            kind = ["good", "no_points", "empty_acceleration", "length_mismatch", "non_finite",
                    "stamp_range", "malformed"][i % 7]
            if kind == "good":
                client.publish_ref(NAMES, q, qd, qdd, t)
                check_outputs(client.wait_outputs(t), MODEL, q, qd, qdd, NAMES, terms=REFERENCE_COMMAND)
                good += 1
                continue
            if kind == "no_points":
                client.publish_ref(NAMES, q, qd, qdd, t, points=False)
            elif kind == "empty_acceleration":
                client.publish_ref(NAMES, q, qd, np.zeros(0), t)
            elif kind == "length_mismatch":
                client.publish_ref(NAMES, q[:5], qd, qdd, t)
            elif kind == "non_finite":
                qdd[rng.integers(6)] = np.nan
                client.publish_ref(NAMES, q, qd, qdd, t)
            elif kind == "stamp_range":
                client.publish_ref(NAMES, q, qd, qdd, t, from_start_ns=0)
                bad = JointTrajectory()          # the same state with an impossible time_from_start
                bad.header.stamp = time_msg(stamps.next(1_000_000))
                bad.joint_names = list(NAMES)
                pt = JointTrajectoryPoint(positions=list(q), velocities=list(qd), accelerations=list(qdd))
                pt.time_from_start.nanosec = 2_000_000_000
                bad.points = [pt]
                client.pub_ref.publish(bad)
                good += 1                                  # the first of the two is good (not waited for)
            else:
                client.pub_ref.publish(garbage(rng))
            sent[kind] += 1
        # everything counted, by reason
        want = {r: int(start[f"rejected.{r}"]) + n for r, n in sent.items()}
        want["stale_joint"] = int(start["rejected.stale_joint"])          # no part was ever pending
        try:
            values = client.wait_diag(lambda v: all(int(v[f"rejected.{r}"]) == n for r, n in want.items()), 30)
        except AssertionError:
            got = client.diag_values()
            raise AssertionError({r: (int(got[f"rejected.{r}"]), n) for r, n in want.items()
                                  if int(got[f"rejected.{r}"]) != n}) from None
        assert int(values["computed_total"]) >= good
        # the node still answers, and nothing it published was NaN or inf
        q, qd, qdd = (rng.uniform(-1, 1, 6) for _ in range(3))
        t = stamps.fresh()
        client.publish_ref(NAMES, q, qd, qdd, t)
        check_outputs(client.wait_outputs(t), MODEL, q, qd, qdd, NAMES, terms=REFERENCE_COMMAND)
        assert outputs_finite(client)
        assert proc.alive()
