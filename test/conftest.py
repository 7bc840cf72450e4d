"""Shared fixtures. ROS tests run inside scripts/netns-run (make test does that)."""
import os

import numpy as np
import pytest

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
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
