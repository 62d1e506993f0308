"""Which agents of the swarm are up, from their liveliness tokens (``formation/<swarm>/alive/<label>``):
one agent's record of the tokens it has seen come and go, and the waits on them.

A neighbour whose token goes while the bus is open is lost: logged, and reported to
``on_neighbour_lost``. A token that comes back (a replacement process) makes the label alive
again; ``appearances`` counts how often each label's token came up, i.e. which process of it is
up, so that a lockstep publisher can wait for a replacement (``wait_process``).
"""
from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from typing import Callable, Iterable

log = logging.getLogger(__name__)

POLL_S = 0.2  # a wait for a process looks at its deadline at least this often


class Presence:
    """The liveliness tokens seen by agent ``label``. ``changed`` is called by the thread that
    reads the tokens; the rest by any thread."""

    def __init__(self, label: int, neighbours: frozenset[int],
                 on_neighbour_lost: Callable[[int], None] | None = None) -> None:
        self.label = label
        self.neighbours = neighbours
        self.on_neighbour_lost = on_neighbour_lost
        self._cond = threading.Condition(threading.Lock())
        self._alive: set[int] = set()
        self._appearances: Counter = Counter()  # label -> liveliness tokens seen come up (processes)
        self._lost: set[int] = set()
        self._closing = False

    def open(self) -> None:
        self._closing = False

    def close(self) -> None:
        """From now on a token that goes is no loss, and every wait returns."""
        self._closing = True
        with self._cond:
            self._cond.notify_all()

    def changed(self, label: int, up: bool) -> None:
        """Agent ``label``'s token came up (``up``) or went."""
        if label == self.label:
            return
        lost = False
        with self._cond:
            if up:
                if label not in self._alive:
                    self._alive.add(label)
                    self._appearances[label] += 1
                    self._lost.discard(label)
                    if label in self.neighbours:
                        log.info("agent %d: neighbour %d is alive", self.label, label)
            elif label in self._alive:
                self._alive.discard(label)
                if label in self.neighbours and not self._closing:
                    self._lost.add(label)
                    lost = True
            self._cond.notify_all()
        if lost:
            log.warning("agent %d: neighbour %d lost (its liveliness token disappeared)", self.label, label)
            if self.on_neighbour_lost is not None:
                self.on_neighbour_lost(label)

    def wait_alive(self, labels: Iterable[int], timeout_s: float) -> bool:
        """Block until every label's token is seen (this agent's own is not waited for); False
        after timeout_s [s] of wall time or on close."""
        wanted = set(labels) - {self.label}
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not wanted <= self._alive:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._closing:
                    return False
                self._cond.wait(remaining)
            return True

    def wait_process(self, label: int, process: int, timeout_s: float) -> bool:
        """Block until agent ``label``'s process number ``process`` is up (its token seen come up
        that many times, and up now); False after timeout_s [s] of wall time or on close."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self._appearances[label] < process or label not in self._alive:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._closing:
                    return False
                self._cond.wait(min(remaining, POLL_S))
            return True

    @property
    def alive(self) -> set[int]:
        """Labels of the swarm whose token is seen, this agent excluded."""
        with self._cond:
            return set(self._alive)

    @property
    def lost(self) -> set[int]:
        """Neighbours seen alive, then gone (until their token comes back)."""
        with self._cond:
            return set(self._lost)
