"""Integration tests: real processes, sockets and Zenoh sessions on 127.0.0.1.

Every test in this folder carries the ``integration`` marker, so that
``python -m pytest -m "not integration"`` runs the pure unit tests alone.
"""
import pytest


def pytest_collection_modifyitems(config, items):
    for item in items:
        if "integration" in item.path.parts:
            item.add_marker(pytest.mark.integration)
