"""Shared fixtures. ROS tests run inside scripts/netns-run (make test does that)."""
import os

import numpy as np
import pytest

os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("RERUN_TELEMETRY_ENABLED", "false")   # never phone home


@pytest.fixture
def rng():
    return np.random.default_rng(20261214)
