"""Integration tests: real processes, sockets and Zenoh sessions on 127.0.0.1.

Every test in this folder carries the ``integration`` marker, so that
``python -m pytest -m "not integration"`` runs the pure unit tests alone.
"""
import pytest

from bridge.lab.autopilot_process import start_autopilot


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "integration" in item.path.parts:
            item.add_marker(pytest.mark.integration)


@pytest.fixture
def autopilot(tmp_path):
    """One real `formation autopilot` process on free ports (bridge/lab/autopilot_process.py),
    stopped after the test. A file that needs several, or other options, defines its own."""
    ap = start_autopilot(str(tmp_path))
    yield ap
    ap.stop()
