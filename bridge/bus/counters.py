"""What one agent's estimate bus counts, safe to read from any thread: the samples it dropped
(by reason, bridge/bus/admission.py ``DROP_REASONS``), the messages it accepted and the ones
the emulated network lost (by neighbour), and the clock offset to the Zenoh router.

Clock offset: a Zenoh router stamps every sample it forwards with its own clock (hybrid logical
clock, NTP64 since the Unix epoch). The offset is the smallest (this host's clock at receipt -
the router's stamp) seen: this host's clock minus the router's, plus the fastest one-way
delivery. None until a stamped sample arrives (peer mode: never; there is no reference clock,
nor a need for one on one machine).
"""
from __future__ import annotations

import threading
from collections import Counter


class BusCounters:
    """The counters of one bus, each read as a copy (``dropped``, ``received``,
    ``emulated_lost``: Counters; ``clock_offset_s`` [s] or None)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._dropped: Counter = Counter()
        self._received: Counter = Counter()
        self._emulated_lost: Counter = Counter()
        self._clock_offset_s: float | None = None

    def drop(self, reason: str) -> None:
        with self._lock:
            self._dropped[reason] += 1

    def accept(self, label: int) -> None:
        with self._lock:
            self._received[label] += 1

    def lose(self, label: int) -> None:
        """Real time: the emulated network lost one message of ``label``."""
        with self._lock:
            self._emulated_lost[label] += 1

    def set_lost(self, totals: dict[int, int]) -> None:
        """Lockstep: the whole-step delivery's totals of lost messages, by neighbour."""
        with self._lock:
            for label, n in totals.items():
                self._emulated_lost[label] = n

    def stamp(self, received_s: float, stamp_s: float) -> None:
        """A sample stamped stamp_s [unix s] by the router arrived at received_s [unix s]."""
        offset = received_s - stamp_s
        with self._lock:
            if self._clock_offset_s is None or offset < self._clock_offset_s:
                self._clock_offset_s = offset

    @property
    def dropped(self) -> Counter:
        with self._lock:
            return Counter(self._dropped)

    @property
    def received(self) -> Counter:
        with self._lock:
            return Counter(self._received)

    @property
    def emulated_lost(self) -> Counter:
        with self._lock:
            return Counter(self._emulated_lost)

    @property
    def clock_offset_s(self) -> float | None:
        with self._lock:
            return self._clock_offset_s
