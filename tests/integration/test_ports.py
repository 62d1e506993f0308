"""The port plan (bridge/swarm/ports.py): PX4's numbering for labels 0-9, ours beyond, no collision
at any size up to 250 vehicles, checked before the launcher starts anything."""
from __future__ import annotations

from bridge.swarm.ports import free_udp_ports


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
