"""The emulated network on the receiving end of a MAVLink link (`formation run --link-net`):
each packet that arrives is lost, delayed or duplicated as a channel of sim/network.py says,
drawn in arrival order from a generator seeded by (seed, sender, receiver).

Both ends of an agent-autopilot link apply it to what they receive. It acts on wall-clock
delivery in both modes: in lockstep a lost setpoint or reply is recovered by the agent's
resend (docs/design/faults-network.md), so the run's result does not change, only its pace.
The wall-clock delivery is the estimate bus's too (bridge/bus/emulation.py ``EdgeEmulation``).
"""
from __future__ import annotations

import time
from typing import Callable

from bridge.bus.emulation import EdgeEmulation
from sim.network import ChannelSpec

# The channel of a link's direction is seeded by (seed, sender, receiver): the autopilot of
# vehicle k is k, its agent AGENT_LINK_ID + k (estimate edges use the labels alone).
AGENT_LINK_ID = 100000
LINK_HELD_BACK_S = 1e-3  # a held-back (reordered) packet waits this much longer [s]


class Impairment(EdgeEmulation):
    """One direction of a link: ``push(item)`` takes in the next packet that arrived, its fate
    indexed by its arrival count."""

    def __init__(self, spec: ChannelSpec, sender: int, receiver: int,
                 clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(spec, sender, receiver, LINK_HELD_BACK_S, clock)
