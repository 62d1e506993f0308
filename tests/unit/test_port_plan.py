"""The port plan (bridge/swarm/ports.py) without binding a port: PX4's numbering for labels 0-9,
ours beyond, no collision at any size up to 250 vehicles, checked before the launcher starts
anything; the ledger of recent picks."""
from __future__ import annotations

import pytest

from bridge.swarm.children import LaunchError
from bridge.swarm.config import RunConfig
from bridge.swarm.launcher import Swarm
from bridge.swarm.ports import MAX_LABEL, PortPlan, PortPlanError, check_port_plan, gcs_port, vehicle_ports
from bridge.scenario.reader import load_scenario


def test_labels_0_to_9_keep_px4s_sitl_ports_exactly():
    for k in range(10):  # PX4 px4-rc.mavlink: 14540 + i, 14580 + i, 18570 + i; the GCS on 14550
        assert vehicle_ports(k) == {"offboard API": 14540 + k, "autopilot offboard end": 14580 + k,
                                    "autopilot GCS end": 18570 + k}
        plan = PortPlan.for_vehicle(k, None)
        assert (plan.offboard_remote, plan.offboard_local, plan.gcs_local, plan.gcs_remote) == \
            (14540 + k, 14580 + k, 18570 + k, 14550)
    assert gcs_port() == 14550


@pytest.mark.parametrize("port_base", [None, 1, 1000, 30000])
def test_no_two_ports_collide_for_any_swarm_up_to_250_vehicles(port_base):
    for n in range(1, 251):
        ports = [gcs_port(port_base)] + [p for k in range(n) for p in vehicle_ports(k, port_base).values()]
        assert len(set(ports)) == len(ports) == 3 * n + 1, n
        assert max(ports) <= 65535
        assert len(check_port_plan(range(n), port_base)) == 3 * n + 1


def test_labels_past_9_stay_off_px4s_own_ports():
    px4 = {14549, 14550} | {p for k in range(10) for p in vehicle_ports(k).values()}
    ours = {p for k in range(10, MAX_LABEL + 1) for p in vehicle_ports(k).values()}
    assert not px4 & ours
    assert len(ours) == 3 * (MAX_LABEL + 1 - 10) and max(ours) < 32768  # below Linux's ephemeral ports


def test_the_check_names_what_collides_or_overflows():
    with pytest.raises(PortPlanError, match="24015 is both the ground-station port and vehicle 15's offboard API"):
        check_port_plan(range(20), None, gcs=24015)
    with pytest.raises(PortPlanError, match="past 65535"):
        check_port_plan(range(20), 50000)
    with pytest.raises(PortPlanError, match=f"label {MAX_LABEL + 1} is outside"):
        check_port_plan([MAX_LABEL + 1], 0)
    assert check_port_plan(range(20), 0) == {}  # free ports: none fixed
    assert len(check_port_plan(range(20), None, gcs=None)) == 60


def test_the_ledger_of_picks_forgets_what_is_older_than_the_hold_and_any_line_it_cannot_read():
    from bridge.swarm.ports import PICK_HOLD_S, _unexpired

    now = 1_000_000.0
    lines = [f"udp 28000 {now - 1:.3f}", f"tcp 28000 {now - PICK_HOLD_S - 1:.3f}", "garbage", "udp x 1", ""]
    assert _unexpired(lines, now) == {("udp", 28000): now - 1}


def test_the_launcher_checks_the_plan_before_starting_anything(tmp_path):
    s = load_scenario("swarm16").with_overrides(profile="realistic")
    swarm = Swarm(RunConfig("swarm16", lockstep=True, port_base=50000), s, out_dir=tmp_path / "run")
    with pytest.raises(LaunchError, match="port plan: vehicle 1's autopilot GCS end would be udp port 68571"):
        swarm.start()
    assert swarm.children == []
    swarm = Swarm(RunConfig("swarm16", lockstep=True, gcs="127.0.0.1:24012"), s, out_dir=tmp_path / "run")
    with pytest.raises(LaunchError, match="24012 is both the ground-station port and vehicle 12's offboard API"):
        swarm.start()
    assert swarm.children == []
