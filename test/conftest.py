"""Shared fixtures. ROS tests run inside scripts/netns-run (make test does that)."""
import os

import numpy as np
import pytest

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


def worker_domain(domain: str, worker: str) -> str:
    """The ROS domain of pytest-xdist worker ``gwK`` (make test runs ``-n 2``): the run's own domain
    (scripts/netns-run's, 1..100) moved on by K within 1..100, so workers' ROS graphs never meet —
    the tests name topics such as /joint_states and /clock alike, and each assumes the domain holds
    only its own processes. Set before any rclpy import: every process a test starts inherits it."""
    base = int(domain)
    if not 1 <= base <= 100:
        raise ValueError(f"ROS_DOMAIN_ID {domain!r} is outside 1..100 (scripts/netns-run draws one there)")
    return str((base - 1 + int(worker.removeprefix("gw"))) % 100 + 1)


if os.environ.get("PYTEST_XDIST_WORKER") and os.environ.get("ROS_DOMAIN_ID"):
    os.environ["ROS_DOMAIN_ID"] = worker_domain(os.environ["ROS_DOMAIN_ID"], os.environ["PYTEST_XDIST_WORKER"])
# Rerun: viewers the tests start get ledyn_ros.viz.rerun_sink.viewer_env() (usage reporting off in
# their environment only); the suite runs inside scripts/netns-run, where only loopback exists.


@pytest.fixture
def rng():
    return np.random.default_rng(20261214)


# ---- the two modes of scripts/netns-run -----------------------------------------------------------
# Tests marked needs_netns need what only the namespace mode has: the network namespace itself
# (only 'lo' in sight, the private /dev/shm, root in it) or namespaces of their own (unshare -m):
# in a fallback run they are reported as not run, with the reason, never silently.
NETNS_MODE = os.environ.get("LEDYN_NETNS_MODE", "none")


def pytest_configure(config):
    config.addinivalue_line("markers", "needs_netns: needs namespaces (scripts/netns-run's namespace mode)")


def pytest_report_header(config):
    return f"scripts/netns-run mode: {NETNS_MODE}"


def pytest_collection_modifyitems(config, items):
    if NETNS_MODE == "namespace":
        return
    reason = (f"needs namespaces (scripts/netns-run's namespace mode); this run's mode is {NETNS_MODE!r} "
              "(run make test where a namespace can be made)")
    for item in items:
        if item.get_closest_marker("needs_netns"):
            item.add_marker(pytest.mark.skip(reason=reason))


def pytest_terminal_summary(terminalreporter):
    skipped = [r for r in terminalreporter.stats.get("skipped", []) if "namespace mode" in str(r.longrepr)]
    if NETNS_MODE != "namespace" or skipped:
        terminalreporter.write_line(
            f"netns-run mode {NETNS_MODE}: {len(skipped)} test(s) that need namespaces not run")
