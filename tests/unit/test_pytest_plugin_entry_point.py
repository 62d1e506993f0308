"""The pytest plugin (bridge/pytest_plugin.py) is registered under its entry point."""
from __future__ import annotations

from importlib.metadata import entry_points


def test_the_plugin_is_registered_as_a_pytest11_entry_point():
    found = [e for e in entry_points(group="pytest11") if e.name == "formation"]
    assert [e.value for e in found] == ["bridge.pytest_plugin"]
