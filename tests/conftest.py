"""Markers by folder and the test runs' recording folder (fixtures live in tests/helpers/).

tests/core/   the pure cores and files: no process, no network          (fast)
tests/sim/    lock-step runs of the whole system in virtual time          (fast to a few seconds each)
tests/nodes/  real ``teleop`` processes over real Zenoh                   (marker ``network``)
"""

import os
import tempfile
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent

# slave and master record every run by default (runs/<role>-<robot>-<time>): nodes that tests start without
# --record write under a temporary folder, never into the checkout's runs/
os.environ.setdefault("TELEOP_RUNS_DIR", tempfile.mkdtemp(prefix="teleop-test-runs-"))


def pytest_collection_modifyitems(config, items):
    for item in items:
        if Path(str(item.fspath)).resolve().is_relative_to(HERE / "nodes"):
            item.add_marker(pytest.mark.network)
