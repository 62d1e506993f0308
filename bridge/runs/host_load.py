"""How busy this machine was over a stretch of wall time, from /proc/stat: the share of its CPU
time its cores were busy, idle, and taken by its host.

A swarm's timing moves with what else the machine does: real-time late steps and neighbour
ages, lockstep speed. On a shared virtual machine the usual cause is the host: "steal" is the
time a virtual CPU wanted to run and the host ran something else. ``formation
run`` records the shares from GO to its report (run.json, summary.json ``machine``), so a
slow or late run says whether the machine or the swarm was the cause.
"""
from __future__ import annotations

import os

# /proc/stat's first line: cpu  user nice system idle iowait irq softirq steal guest guest_nice;
# the indices (after "cpu") of the states that are not busy
_IDLE, _IOWAIT, _STEAL = 3, 4, 7


def cpu_ticks() -> tuple[int, ...] | None:
    """The machine's CPU time so far by state, the first eight fields of /proc/stat's "cpu" line
    [clock ticks]; None where it cannot be read (not Linux)."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        if fields[0] != "cpu" or len(fields) < 9:
            return None
        return tuple(int(x) for x in fields[1:9])
    except (OSError, ValueError, IndexError):
        return None


def shares_pct(before: tuple[int, ...] | None, after: tuple[int, ...] | None) -> dict | None:
    """Between two ``cpu_ticks``: ``cores`` (this machine's), and the shares of the CPU time
    in between [%] that were ``busy`` (user, system, interrupts), ``idle`` (iowait included)
    and ``steal`` (taken by the host); None without two readings or time between them."""
    if before is None or after is None:
        return None
    d = [b - a for a, b in zip(before, after)]
    total = sum(d)
    if total <= 0:
        return None

    def pct(n: int) -> float:
        return round(100.0 * n / total, 1)

    idle = d[_IDLE] + d[_IOWAIT]
    return {"cores": os.cpu_count(), "busy_pct": pct(total - idle - d[_STEAL]), "idle_pct": pct(idle),
            "steal_pct": pct(d[_STEAL])}
