"""The dynamics core imports numpy and nothing from ROS (or rerun, or matplotlib)."""
import subprocess
import sys


def test_core_does_not_import_ros():
    code = ("import sys, ledyn_ros.dynamics as d, ledyn_ros.analysis.paper; "
            "d.split_torques(d.load_model('puma560'), [0.1]*6, [0.2]*6, [0.3]*6); "
            "bad = [m for m in ('rclpy', 'rerun', 'matplotlib', 'sensor_msgs', 'mcap') if m in sys.modules]; "
            "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
