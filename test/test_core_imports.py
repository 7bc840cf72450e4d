"""The core imports numpy and nothing from ROS (or rerun, or matplotlib); the bag format no ROS."""
import subprocess
import sys


def assert_not_imported(code: str, banned) -> None:
    """Run ``code`` in a fresh interpreter; none of the ``banned`` modules may be loaded after it."""
    check = (f"{code}; import sys; bad = [m for m in {tuple(banned)!r} if m in sys.modules]; "
             "print(bad); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr


def test_core_does_not_import_ros():
    assert_not_imported("import ledyn_ros.dynamics as d, ledyn_ros.analysis.paper; "
                        "d.split_torques(d.load_model('puma560'), [0.1]*6, [0.2]*6, [0.3]*6)",
                        ("rclpy", "rerun", "matplotlib", "sensor_msgs", "mcap"))


def test_the_bag_format_imports_no_ros():
    """``ledyn_ros.bags`` is shared by the ROS layer and the offline analysis: neither rclpy, nor
    message packages, nor the analysis."""
    assert_not_imported("import ledyn_ros.bags, ledyn_ros.bags.definitions as d; "
                        "d.message_definition('sensor_msgs/msg/JointState')",
                        ("rclpy", "sensor_msgs", "builtin_interfaces", "ledyn_ros.analysis", "ledyn_ros.ros"))


def test_the_ros_layer_does_not_import_the_analysis():
    """``ros/`` and ``analysis/`` share the bag format through ``ledyn_ros.bags``; neither imports the other."""
    assert_not_imported("import importlib, pkgutil, ledyn_ros.ros as r; "
                        "[importlib.import_module('ledyn_ros.ros.' + m.name) for m in pkgutil.iter_modules(r.__path__)]",
                        ("ledyn_ros.analysis",))
