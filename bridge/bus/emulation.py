"""The emulated network on wall-clock delivery, at the receiving end (docs/design/faults-network.md):
``EdgeEmulation``, one directed edge, the one copy of how a message's fate (sim/network.py
``Channel``) becomes its wall-clock delivery; and ``RealtimeNetwork``, the estimate bus's
edges in real time with the thread that hands delayed messages over.

It is applied on the receiving side so that an agent cannot tell an emulated loss from a real
one. Users: the estimate bus in real time (an edge per neighbour, a message's fate indexed by
its step, partitions by its sim time) and the MAVLink links (bridge/mavlink/link_emulation.py
``Impairment``: a packet's fate indexed by its arrival count). In lockstep the bus delivers on
whole steps instead (bridge/bus/inbox.py), with the same channels.
"""
from __future__ import annotations

import heapq
import threading
import time
from collections.abc import Callable, Iterable

from agents.messages import EstimateMessage
from sim.network import Channel, ChannelSpec, NetworkModel

IDLE_WAIT_S = 0.1  # the delivery thread looks at its stop flag at least this often [s]


class EdgeEmulation:
    """One directed edge's emulated network on wall-clock delivery: an item that arrives is
    lost, handed over now (once, or twice if duplicated) or held until its delay is over, as
    the edge's channel (seeded by (seed, sender, receiver)) says for its index (by default
    its arrival count: 0, 1, 2, ...; the channel's first fate is index -1's). A held-back
    (reordered) item waits ``held_back_s`` [s] more, so that the next one overtakes it.
    ``clock``: monotonic seconds. Not thread-safe: one user at a time."""

    def __init__(self, spec: ChannelSpec, sender: int, receiver: int, held_back_s: float,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.channel = Channel(spec, sender, receiver)
        self.held_back_s = held_back_s
        self.clock = clock
        self._arrivals = 0
        self._seq = 0
        self._held: list = []  # (deliver at, seq, item), a heap
        self.lost = 0
        self.delayed = 0
        self.duplicated = 0

    def push(self, item, index: int | None = None, cut: bool = False) -> list:
        """Take in one arrived item, of this index (``cut``: a partition cuts the edge now);
        returns the items to hand over now: it, twice, or none (lost, or held until ``due``)."""
        fate = self.channel.fate(self._arrivals if index is None else index)
        self._arrivals += 1
        if fate.lost or cut:
            self.lost += 1
            return []
        copies = 2 if fate.duplicated else 1
        self.duplicated += copies - 1
        delay = fate.delay_s + (self.held_back_s if fate.held_back else 0.0)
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
        """How long until the next held item is due [s] (0 if it is), None if none is held."""
        return None if not self._held else max(self._held[0][0] - self.clock(), 0.0)


def held_back_s(spec: ChannelSpec, dt_s: float | None) -> float:
    """How much longer an estimate held back (reordered) waits: one period more, the edge's
    delay or the outer step dt_s [s], whichever is longer."""
    return max(spec.delay_ms * 1e-3, dt_s or 0.0)


class RealtimeNetwork:
    """Real time: the estimate network, emulated on each neighbour's edge to ``receiver``.

    ``receive`` takes in an admitted message and hands it to ``deliver(label, msg)`` now, or
    later from a thread of its own (``start``/``stop``); ``on_lost(label)`` is called for each
    message lost on the channel or cut by a partition (at its sim time t_s)."""

    def __init__(self, network: NetworkModel, receiver: int, neighbours: Iterable[int], dt_s: float | None,
                 deliver: Callable[[int, EstimateMessage], None], on_lost: Callable[[int], None],
                 clock: Callable[[], float] = time.monotonic) -> None:
        self.network, self.receiver = network, receiver
        self._edges = {j: EdgeEmulation(network.spec(j, receiver), j, receiver,
                                        held_back_s(network.spec(j, receiver), dt_s), clock)
                       for j in sorted(neighbours)}
        self._deliver, self._on_lost = deliver, on_lost
        self._cond = threading.Condition(threading.Lock())
        self._thread: threading.Thread | None = None
        self._stopping = False

    def receive(self, label: int, msg: EstimateMessage) -> None:
        edge = self._edges[label]
        cut = self.network.cut(label, self.receiver, msg.t_s)
        with self._cond:
            lost_before = edge.lost
            now = edge.push(msg, msg.step, cut)
            lost = edge.lost > lost_before
            if not now and not lost:
                self._cond.notify_all()  # a message is held: the delivery thread looks at its due time
        if lost:
            self._on_lost(label)
        for m in now:
            self._deliver(label, m)

    def start(self, name: str) -> None:
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        """Stop the delivery thread (what is still held is never delivered)."""
        self._stopping = True
        with self._cond:
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None

    def _run(self) -> None:
        """Hand each held message over when it is due."""
        edges = self._edges
        while not self._stopping:
            with self._cond:
                due = [(j, m) for j, edge in edges.items() for m in edge.due()]
                if not due:
                    waits = [w for edge in edges.values() if (w := edge.next_due_in_s()) is not None]
                    self._cond.wait(min(min(waits, default=IDLE_WAIT_S), IDLE_WAIT_S))
            for j, m in due:
                self._deliver(j, m)
