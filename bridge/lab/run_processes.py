"""A running swarm's child processes, found by their titles: every agent and autopilot of a
`formation run` carries `bridge.cli agent|autopilot ... --vehicle K ... --out DIR` in its
command line, whether the launcher started a new interpreter or forked one
(bridge/swarm/fork_server.py sets the title)."""
from __future__ import annotations

import os
from pathlib import Path


def swarm_processes(out: Path) -> dict[str, int]:
    """The agent and autopilot processes of the run writing to ``out``: 'agent1', 'autopilot2', ... -> PID."""
    found = {}
    for pid in (p for p in os.listdir("/proc") if p.isdigit()):
        try:
            # A forked child's title (bridge/swarm/fork_server.py) is its command line in one string.
            argv = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").split()
        except OSError:
            continue
        if b"bridge.cli" not in argv or str(out).encode() not in b" ".join(argv):
            continue
        for role in (b"agent", b"autopilot"):
            if role in argv:
                found[(role + argv[argv.index(b"--vehicle") + 1]).decode()] = int(pid)
    return found
