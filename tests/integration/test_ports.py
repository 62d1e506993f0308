"""The port plan (bridge/swarm/ports.py): PX4's numbering for labels 0-9, ours beyond, no collision
at any size up to 250 vehicles, checked before the launcher starts anything."""
from __future__ import annotations

import pytest

from bridge.swarm.children import LaunchError
from bridge.swarm.config import RunConfig
from bridge.swarm.launcher import Swarm
from bridge.swarm.ports import (
    MAX_LABEL,
    PortPlan,
    PortPlanError,
    check_port_plan,
    free_udp_ports,
    gcs_port,
    vehicle_ports,
)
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


def test_free_ports_picked_together_are_distinct_and_outside_the_ephemeral_range():
    ports = free_udp_ports(300)
    assert len(set(ports)) == 300
    low, high = map(int, open("/proc/sys/net/ipv4/ip_local_port_range").read().split()[:2])
    assert not [p for p in ports if low <= p <= high or p < 27000]  # no outgoing connection takes them


def test_launchers_picking_free_ports_at_the_same_moment_never_pick_the_same_one():
    """Picked ports are released and bound later by the children they are for: the host's
    ledger of recent picks keeps simultaneous pickers apart. Four processes pick 250 UDP ports
    each at once; out of the ~10 000 candidates, random picks alone would share about 35."""
    import subprocess
    import sys

    code = ("import sys; from bridge.swarm.ports import free_udp_ports; sys.stdin.readline(); "
            "print(' '.join(map(str, free_udp_ports(250))))")
    procs = [subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
             for _ in range(4)]
    try:
        for p in procs:  # all started (imports done), then all told to pick at once
            p.stdin.write("go\n")
            p.stdin.flush()
        picks = [set(map(int, p.communicate(timeout=60)[0].split())) for p in procs]
    finally:
        for p in procs:
            p.kill()
    assert [len(x) for x in picks] == [250] * 4
    assert len(set.union(*picks)) == 1000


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
