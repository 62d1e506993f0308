"""MAVSDK (the native `mavsdk` package) as the integration tests use it: a ground station listening
on ``udpin://0.0.0.0:PORT``, as against PX4 SITL, and the first autopilot it discovers."""
from __future__ import annotations

from contextlib import contextmanager

DISCOVERY_TIMEOUT_S = 10.0


@contextmanager
def mavsdk_autopilot(port: int, timeout_s: float = DISCOVERY_TIMEOUT_S):
    """Yields the MAVSDK ``System`` of the autopilot that talks to ``port``; MAVSDK stops after."""
    from mavsdk import ComponentType, Configuration, Mavsdk

    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    with Mavsdk(cfg) as mavsdk:
        assert int(mavsdk.add_any_connection(f"udpin://0.0.0.0:{port}")) == 0
        system = mavsdk.first_autopilot(timeout_s)
        assert system is not None, f"no autopilot on {port}"
        yield system
