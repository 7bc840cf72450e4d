"""The report's experiment through the running node, over real topics (Zomaya & Morris 1988, §4.2).

For each load (0, 1, 2 kg: Tables 2, 3, 4) the sweep publishes the payload on ``payload``
(geometry_msgs/InertiaStamped in the last link's frame), waits until the node's /diagnostics show it
in effect, then for each speed v (0.5 … 3.0) publishes one ``reference`` point q = 0.4, q̇ = q̈ = v
(rad, rad/s, rad/s²; m, m/s, m/s² for the Stanford arm's prismatic joint 3) and waits for the
node's ``~/total`` with the same stamp. The node (state_source=reference, payload_model=paper,
record=true) writes the bag; the sweep only drives it, and finishes.

    paper_sweep --model stanford [--speeds 0.5,1,...] [--loads 0,1,2] [--node /inverse_dynamics]
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
import time
from dataclasses import dataclass, field

import numpy as np

from ..bags.stamps import stamp_ns
from ..dynamics import LedynError, load_model, split_torques
from ..dynamics.report_points import LOADS, OPERATING_V, operating_state
from .supervisor import parsed_args

EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


class SweepError(RuntimeError):
    """The node did not answer, or answered in a way the sweep cannot use."""


@dataclass
class Sample:
    load_kg: float
    v: float
    stamp_ns: int
    total: np.ndarray                     # the node's ~/total, model joint order
    expected: np.ndarray                  # the core's total for the same state and payload

    @property
    def deviation(self) -> float:
        return float(np.max(np.abs(self.total - self.expected)))


@dataclass
class SweepResult:
    model: str
    samples: list[Sample] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def max_deviation(self) -> float:
        return max((s.deviation for s in self.samples), default=0.0)

    def to_csv(self, path) -> None:
        with open(path, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["model", "load_kg", "v", "stamp_ns"] + [f"total_{i + 1}" for i in
                                                                 range(len(self.samples[0].total))]
                       if self.samples else ["model", "load_kg", "v", "stamp_ns"])
            for s in self.samples:
                w.writerow([self.model, s.load_kg, s.v, s.stamp_ns] + [repr(float(x)) for x in s.total])


def _floats(text: str, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{what} must be comma-separated numbers, got {text!r}") from None
    if not vals or not all(math.isfinite(x) for x in vals):
        raise argparse.ArgumentTypeError(f"{what} must be finite numbers, got {text!r}")
    return vals


def parse_args(argv):
    p = argparse.ArgumentParser(prog="paper_sweep", description=__doc__.split("\n\n")[0])
    p.add_argument("--model", default="puma560", help="the model the node runs (name or path)")
    p.add_argument("--speeds", type=lambda s: _floats(s, "--speeds"), default=OPERATING_V,
                   help="comma-separated speeds v (default: the report's 0.5..3.0)")
    p.add_argument("--loads", type=lambda s: _floats(s, "--loads"), default=LOADS,
                   help="comma-separated loads in kg (default 0,1,2)")
    p.add_argument("--node", default="/inverse_dynamics", help="the node's fully qualified name")
    p.add_argument("--timeout", type=float, default=20.0,
                   help="seconds to wait for the node (discovery, payload, each answer)")
    p.add_argument("--out", default=None, help="write the node's answers to this CSV")
    p.add_argument("--wait-joint-states", action="store_true",
                   help="start only once the node's diagnostics show it receives joint_states "
                        "(an arm, real or simulated, runs alongside and belongs in the bag: the node "
                        "takes joint_states only with record:=true or state_source:=joint_states)")
    p.add_argument("--payload-model", choices=("paper", "rigid_body"), default="paper",
                   help="the payload model the node must run with (checked in its diagnostics)")
    a = p.parse_args(argv)
    if any(v < 0 for v in a.loads):
        p.error("--loads must be >= 0")
    if not (a.timeout > 0 and math.isfinite(a.timeout)):
        p.error("--timeout must be > 0")
    if not a.node.startswith("/"):
        a.node = "/" + a.node
    return a


class PaperSweep:
    """Drives the node; ``run()`` returns a SweepResult or raises SweepError."""

    def __init__(self, model, speeds=OPERATING_V, loads=LOADS, node_name="/inverse_dynamics",
                 timeout_s=20.0, payload_model="paper", log=print, wait_joint_states=False):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import InertiaStamped
        from rclpy.node import Node
        from sensor_msgs.msg import JointState
        from trajectory_msgs.msg import JointTrajectory

        from ..ros import qos

        self.rclpy = rclpy
        self.model = model
        self.speeds, self.loads = tuple(speeds), tuple(loads)
        self.node_name = node_name
        self.timeout_s = timeout_s
        self.payload_model = payload_model
        self.wait_joint_states = wait_joint_states
        self.log = log
        self.node = Node("paper_sweep")
        self._answers: dict[int, np.ndarray] = {}
        self._diag: dict[str, str] | None = None
        self._diag_count = 0
        self._last_stamp = 0
        self._loaded_kg = 0.0
        self.pub_ref = self.node.create_publisher(JointTrajectory, "reference", qos.REFERENCE)
        self.pub_payload = self.node.create_publisher(InertiaStamped, "payload", qos.PAYLOAD)
        self.sub_total = self.node.create_subscription(JointState, f"{node_name}/total", self._on_total,
                                                       qos.OUTPUT)
        self.sub_diag = self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag,
                                                      qos.DIAGNOSTICS)

    # ---- callbacks
    def _on_total(self, msg):
        stamp = stamp_ns(msg.header.stamp)
        try:
            idx = [list(msg.name).index(j) for j in self.model.joint_names]
            self._answers[stamp] = np.asarray(msg.effort, dtype=float)[idx]
        except (ValueError, IndexError):
            self.log(f"paper_sweep: ignoring a ~/total without the model's joints: {list(msg.name)}")

    def _on_diag(self, msg):
        for st in msg.status:
            if st.name.startswith(f"{self.node_name}:"):
                self._diag = {kv.key: kv.value for kv in st.values}
                self._diag_count += 1

    # ---- helpers
    def _spin_until(self, cond, timeout_s, what):
        deadline = time.monotonic() + timeout_s
        while not cond():
            if time.monotonic() > deadline:
                raise SweepError(f"timed out after {timeout_s:g} s waiting for {what}")
            if not self.rclpy.ok():
                raise SweepError("interrupted")
            self.rclpy.spin_once(self.node, timeout_sec=0.02)

    def _stamp(self) -> int:
        t = max(self.node.get_clock().now().nanoseconds, self._last_stamp + 1_000)
        self._last_stamp = t
        return t

    def wait_for_node(self):
        self._spin_until(lambda: self.pub_ref.get_subscription_count() > 0
                         and self.pub_payload.get_subscription_count() > 0
                         and self.sub_total.get_publisher_count() > 0,
                         self.timeout_s, f"the node {self.node_name} (reference, payload and "
                                         f"{self.node_name}/total matched)")
        self._spin_until(lambda: self._diag is not None, self.timeout_s, f"{self.node_name}'s /diagnostics")
        d = self._diag
        if d.get("state_source") != "reference":
            raise SweepError(f"the node runs with state_source={d.get('state_source')!r}; the sweep needs "
                             f"state_source:=reference")
        if d.get("payload_model") != self.payload_model:
            raise SweepError(f"the node runs with payload_model={d.get('payload_model')!r}, expected "
                             f"{self.payload_model!r} (the report's eq. 18 is 'paper')")
        if d.get("model") not in (self.model.name, None):
            raise SweepError(f"the node runs model {d.get('model')!r}, the sweep was given {self.model.name!r}")
        names = d.get("joint_names", "")
        if names and names.split(",") != list(self.model.joint_names):
            raise SweepError(f"the node's joints {names} are not the model's {self.model.joint_names}")
        if self.wait_joint_states:        # an arm (e.g. the sim) runs alongside: start once the node hears it
            def hearing():
                try:
                    return int(self._diag.get("received.joint_states", "0")) > 0
                except ValueError:
                    return False
            self._spin_until(hearing, self.timeout_s, f"{self.node_name} to receive joint_states "
                                                      f"(--wait-joint-states; the node subscribes to them only "
                                                      f"with record:=true or state_source:=joint_states)")

    def set_payload(self, load: float, published: int):
        from ..ros.conversions import payload_msg
        # COM at the frame origin, no inertia of its own: eq. 18 takes the last link's COM and radii of gyration
        self.pub_payload.publish(payload_msg(load, frame_id=self.model.links[-1].name,
                                             stamp_ns=self.node.get_clock().now().nanoseconds))
        seen = self._diag_count

        def in_effect():
            d = self._diag
            if d is None or self._diag_count <= seen:
                return False
            try:
                got = float(d.get("payload_mass_kg", "nan"))
                received = int(d.get("received.payload", "0"))
            except ValueError:
                return False
            return received >= published and abs(got - load) <= 1e-12 * max(1.0, load)

        self._spin_until(in_effect, self.timeout_s, f"the node to report a {load:g} kg payload in /diagnostics")

    def point(self, v: float, expected_model) -> Sample:
        from ..ros.conversions import reference_msg
        q, qd, _ = operating_state(self.model, v)
        for attempt in range(2):                  # one resend, with a new stamp, if nothing came back
            stamp = self._stamp()                 # time_from_start 0: the answer has the header stamp
            self.pub_ref.publish(reference_msg(self.model.joint_names, q, qd, qd, stamp))
            try:
                self._spin_until(lambda: stamp in self._answers, self.timeout_s / 2,
                                 f"{self.node_name}/total stamped {stamp}")
                break
            except SweepError:
                if attempt == 1:
                    raise
                self.log(f"paper_sweep: no answer for v={v:g}, sending it again")
        expected = split_torques(expected_model, q, qd, qd).total
        return Sample(float(self._loaded_kg), float(v), stamp, self._answers.pop(stamp), expected)

    def run(self) -> SweepResult:
        t0 = time.monotonic()
        result = SweepResult(self.model.name)
        self.wait_for_node()
        for k, load in enumerate(self.loads, start=1):
            self.set_payload(load, k)
            self._loaded_kg = load
            expected_model = (self.model.with_payload(load, payload_model=self.payload_model) if load > 0
                              else self.model)
            for v in self.speeds:
                result.samples.append(self.point(v, expected_model))
            self.log(f"paper_sweep: {self.model.name} {load:g} kg: {len(self.speeds)} points answered")
        result.seconds = time.monotonic() - t0
        return result

    def close(self):
        self.node.destroy_node()


def main(argv=None) -> int:
    import rclpy
    from rclpy.utilities import remove_ros_args

    args_all = sys.argv if argv is None else ["paper_sweep", *argv]
    args = parsed_args(parse_args, remove_ros_args(args_all)[1:])
    if isinstance(args, int):
        return args
    try:
        model = load_model(args.model)
    except (LedynError, OSError, ImportError) as e:
        print(f"paper_sweep: model: {e}", file=sys.stderr)
        return EXIT_USAGE
    rclpy.init(args=args_all)
    sweep = None
    try:
        sweep = PaperSweep(model, args.speeds, args.loads, args.node, args.timeout, args.payload_model,
                           wait_joint_states=args.wait_joint_states)
        result = sweep.run()
    except SweepError as e:
        print(f"paper_sweep: {e}", file=sys.stderr)
        return EXIT_FAILED
    except KeyboardInterrupt:
        print("paper_sweep: interrupted", file=sys.stderr)
        return EXIT_FAILED
    finally:
        if sweep is not None:
            sweep.close()
        rclpy.try_shutdown()
    if args.out:
        try:
            result.to_csv(args.out)
        except OSError as e:
            print(f"paper_sweep: cannot write {args.out}: {e}", file=sys.stderr)
            return EXIT_FAILED
    print(f"paper_sweep: {model.name}: {len(result.samples)} operating points in {result.seconds:.1f} s; "
          f"node's ~/total vs the core: max |Δ| = {result.max_deviation:.3g} N·m")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
