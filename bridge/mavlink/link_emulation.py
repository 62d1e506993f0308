"""The emulated network on the receiving end of a MAVLink link (`formation run --link-net`):
each packet that arrives is lost, delayed or duplicated as a channel of sim/network.py says,
drawn in arrival order from a generator seeded by (seed, sender, receiver).

Both ends of an agent-autopilot link apply it to what they receive. It acts on wall-clock
delivery in both modes: in lockstep a lost setpoint or reply is recovered by the agent's
resend (DESIGN.md "Faults"), so the run's result does not change, only its pace.
"""
from __future__ import annotations

import heapq
import time
from typing import Callable

from sim.network import Channel, ChannelSpec

# The channel of a link's direction is seeded by (seed, sender, receiver): the autopilot of
# vehicle k is k, its agent AGENT_LINK_ID + k (estimate edges use the labels alone).
AGENT_LINK_ID = 100000


class Impairment:
    def __init__(self, spec: ChannelSpec, sender: int, receiver: int,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.channel = Channel(spec, sender, receiver)
        self.clock = clock
        self._count = 0
        self._seq = 0
        self._held: list = []  # (deliver at, seq, item)
        self.lost = 0
        self.delayed = 0
        self.duplicated = 0

    def push(self, item) -> list:
        """Take in one arrived item; returns the items to hand over now (it, twice, or none)."""
        fate = self.channel.fate(self._count)
        self._count += 1
        if fate.lost:
            self.lost += 1
            return []
        copies = 2 if fate.duplicated else 1
        self.duplicated += copies - 1
        delay = fate.delay_s + (1e-3 if fate.held_back else 0.0)
        if delay <= 0.0:
            return [item] * copies
        self.delayed += 1
        for _ in range(copies):
            self._seq += 1
            heapq.heappush(self._held, (self.clock() + delay, self._seq, item))
        return []

    def due(self) -> list:
        """The held items whose time has come, in order."""
        now, out = self.clock(), []
        while self._held and self._held[0][0] <= now:
            out.append(heapq.heappop(self._held)[2])
        return out

    def next_due_in_s(self) -> float | None:
        return None if not self._held else max(self._held[0][0] - self.clock(), 0.0)
