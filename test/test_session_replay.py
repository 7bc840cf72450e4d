"""Issue 26: a bag the node recorded, its recorded inputs run through the same session offline
(``analysis.session_replay``), gives back every recorded output bit for bit, and the same
rejections for the same reasons.

The real node records with a low-pass on q̈ (acceleration_cutoff_hz > 0) a run with two payload
changes (and a refused one), states refused for many reasons (the model's velocity and position
limits among them), a part given up (stale_joint), states in two messages with positions only
for one joint, an unstamped state and a clock reset (stamps 5 s back)."""
import math

import numpy as np
import pytest

from ledyn_ros.analysis import cli
from ledyn_ros.analysis.bag_tables import Recompute
from ledyn_ros.analysis.session_replay import replay
from ledyn_ros.dynamics import load_model
from ledyn_ros.pipeline.session import OUTPUTS
from node_support import Client, NodeProcess, Stamps, init_rclpy, shutdown_rclpy, stamp_origin, unique_ns
from test_pipeline_rules import URDF

pytestmark = pytest.mark.timeout(300)
NAMES = ["j1", "j2", "j3"]
MS = 1_000_000


def good(rng):
    return [rng.uniform(-0.9, 0.9), rng.uniform(-3, 3), rng.uniform(0.0, 0.3)], list(rng.uniform(-1, 1, 3) * 0.4)


def test_recorded_inputs_through_the_session_give_the_recorded_outputs_bit_for_bit(tmp_path, rng):
    urdf = tmp_path / "limits.urdf"
    urdf.write_text(URDF)
    bag_dir = tmp_path / "bags"
    init_rclpy()
    ns = unique_ns()
    proc = NodeProcess("-p", f"model:={urdf}", "-p", "record:=true", "-p", f"bag_dir:={bag_dir}",
                       "-p", "acceleration_cutoff_hz:=25.0", "-p", "diagnostics_period:=0.2",
                       "-p", "velocity_limit_factor:=2.0", "-p", "position_limit_margin:=0.2", ns=ns)
    client = Client(ns)
    answered = []

    def send(names, q, qd, t, answer=True):
        client.publish_js(names, np.array(q, float), np.array(qd, float), t)
        if answer:
            answered.append(t)
            client.wait_outputs(t)
        else:       # a refused state answers nothing: the next good one shows it was processed
            q2, qd2 = good(rng)
            send(NAMES, q2, qd2, stamps.next(MS))

    def payload(mass, com, frame, want):
        client.publish_payload(mass, com, np.eye(3) * 1e-3, frame)
        client.wait_diag(want)

    try:
        client.wait_connected(proc)
        stamps = Stamps(stamp_origin())
        client.warm_up(lambda t: client.publish_js(NAMES, np.zeros(3), np.zeros(3), t), stamps)
        base = int(client.wait_diag(lambda v: True)["computed_total"])       # the warm-up's answers
        for _ in range(15):
            send(NAMES, *good(rng), stamps.next(MS))
        payload(1.0, (0.05, 0.0, 0.0), "l3", lambda v: v["payload_mass_kg"] == "1.0")
        for _ in range(15):
            send(NAMES, *good(rng), stamps.next(MS))
        q, qd = good(rng)
        client.publish_js(NAMES[:2], np.array(q[:2]), np.array(qd[:2]), stamps.next(MS))   # a part...
        stamps.next(10 * MS)                                  # ...given up by a state 10 ms on: stale_joint
        send(NAMES, q, qd, stamps.next(MS))
        # joints in two messages under one stamp, j3 positions only (its q̇ from positions): one
        # answer per state, the first not answered (no earlier position of j3)
        for k in range(6):
            t = stamps.next(MS)
            client.publish_js(NAMES[:2], np.array(q[:2]), np.array(qd[:2]), t)
            if k == 0:
                client.publish_js(NAMES[2:], np.array([q[2]]), np.zeros(0), t)
            else:
                send(NAMES[2:], [q[2] + 0.0004 * k], [], t)
        send(NAMES, q, [qd[0], math.nan, qd[2]], stamps.next(MS), answer=False)      # non_finite
        send(NAMES, q, [0.0, 1e308, 0.0], stamps.next(MS), answer=False)             # velocity_limit
        send(NAMES, [2.0, 0.0, 0.1], qd, stamps.next(MS), answer=False)              # position_limit
        send(NAMES, q, qd, stamps.t, answer=False)                                    # stamp_repeated
        send(NAMES, q, qd, stamps.t - MS // 2, answer=False)                          # stamp_backwards
        payload(2.0, (0, 0, 0), "world", lambda v: int(v["rejected.payload_frame"]) == 1)
        payload(0.5, (0.0, 0.02, 0.01), "l3", lambda v: v["payload_mass_kg"] == "0.5")
        for _ in range(15):
            send(NAMES, *good(rng), stamps.next(MS))
        stamps.t -= 5_000_000_000                                                     # a clock reset
        for _ in range(15):
            send(NAMES, *good(rng), stamps.next(MS))
        client.publish_js(NAMES, *map(np.array, good(rng)), 0)                       # unstamped: receive time
        client.wait_diag(lambda v: int(v["computed_total"]) == base + len(answered) + 1)
        stamps.t += 100 * MS          # ...then stamped again, an hour before it: another reset
        for _ in range(5):
            send(NAMES, *good(rng), stamps.next(MS))
        final = client.wait_diag(lambda v: int(v["computed_total"]) == base + len(answered) + 1)
        rc, _ = proc.stop()
        assert rc == 0, proc.log()
    finally:
        client.close()
        proc.close()
        shutdown_rclpy()

    (bag,) = list(bag_dir.iterdir())
    r = replay(bag)
    assert r.session.config.acceleration_cutoff_hz == 25.0 and r.session.config.velocity_limit_factor == 2.0
    assert r.samples == base + len(answered) + 1 == int(final["computed_total"])
    for k in OUTPUTS:
        assert len(r.recorded[k]) == r.samples, k
        assert r.outputs[k] == r.recorded[k], k                  # every float, bit for bit, in order
    computed = np.array([v for _, v in r.outputs["inertial"]])
    assert np.all(np.isfinite(computed)) and np.any(computed != 0.0)
    # the same rejections, for the same reasons, as the node counted them
    node = {k.split(".", 1)[1]: int(v) for k, v in r.diagnostics.items() if k.startswith("rejected.") and int(v)}
    offline = {k: v for k, v in r.session.stats.rejected.items() if v}
    assert offline == node
    assert int(r.diagnostics["velocity_estimated"]) == r.session.stats.velocity_estimated == 5
    for reason in ("stale_joint", "non_finite", "velocity_limit", "position_limit", "stamp_repeated",
                   "stamp_backwards", "payload_frame"):
        assert node.get(reason, 0) >= 1, reason
    assert int(r.diagnostics["clock_reset"]) == r.session.stats.clock_resets >= 2
    assert int(r.diagnostics["acceleration_not_estimated"]) == r.session.stats.not_estimated
    assert r.session.arm.payload[0] == 0.5
    assert r.mismatches() == {}
    # the low-pass matters here: the raw backward difference gives other q̈, so other torques
    raw = replay(bag, acceleration_cutoff_hz=0.0).mismatches()
    assert raw.get("inertial", 0) > r.samples // 2 and "gravity" not in raw
    # the run tables take the node's q̈ too (filtered, from the bag's options): the split recomputed
    # from the recorded states (batched, so to rounding) is the recorded one
    re = Recompute("limits", "rigid_body", model=load_model(str(urdf)))
    _, run = cli.analyse_bag(bag, recompute=re, progress=False)
    assert re.samples == r.samples - int(r.diagnostics["acceleration_not_estimated"])   # those are left out
    assert max(d.max() for d in re.max_diff.values()) < 1e-9
    assert run.result().payload_rejected == {"payload_frame": 1}
