"""How an agent process runs (``AgentOptions``) and the error that ends it (``AgentError``).

Every part of the agent (bridge/nodes/agent.py and the loops and helpers beside it) reads these;
bridge/cli/agent.py builds the options from its command line.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path


class AgentError(RuntimeError):
    """The agent cannot go on; the message says why."""


@dataclass
class AgentOptions:
    lockstep: bool
    duration_s: float
    out_dir: Path | None = None
    epoch_unix_s: float | None = None  # real time: the swarm's t = 0
    link_timeout_s: float = 10.0  # wall-clock watchdog for a hung autopilot (a live neighbour: twice it)
    stream_setpoints: int = 20  # before OFFBOARD, as PX4 requires a stream
    resend_s: float = 0.01  # lockstep: a setpoint unanswered this long is sent again (doubling to 0.2 s)
    join_step: int = 0  # > 0: a replacement (logs appended). Lockstep: it joins at this step (NEVER: only keeps the clock)
    clock_offset_s: float = 0.0  # real time: added to this host's wall clock (emulates an unsynchronised host)
    start_timeout_s: float = 60.0  # wall-clock wait for the neighbours' first messages (other hosts start later)
    max_clock_skew_s: float = 0.01  # real time: refuse to engage if this host's clock is further off the router's; 0: off
