"""What one agent holds of its neighbours' estimates: the newest message of each and the last
steps (``Mailbox``, both clocks), and the lockstep inbox (``LockstepInbox``): the wait for the
messages an outer step needs and their delivery on whole steps.

Lockstep delivery is sim/network.py's ``StepInbox``, the very code the reference simulator
runs, so that a degraded lockstep run reproduces it: at step k every neighbour that sends at
step k - 1 must have sent it; its fate on the emulated network decides at which later step it
is delivered (docs/design/time.md, docs/design/faults-network.md).
"""
from __future__ import annotations

import logging
import threading
import time
from typing import Callable, Iterable, Protocol

from agents.messages import EstimateMessage
from sim.faults import NEVER
from sim.network import NetworkModel, StepInbox

log = logging.getLogger(__name__)

HISTORY_STEPS = 8  # real time: messages kept per neighbour, for ``get(label, step)`` (lockstep: every step still needed)
ON_WAIT_PERIOD_S = 0.2  # a lockstep wait calls its on_wait this often [s of wall time]
LISTEN_POLL_S = 0.001  # real time, before the first step: a sample is handled (its router stamp compared) this soon after it arrives [wall s]


class BusTimeout(RuntimeError):
    """A lockstep wait for neighbours' messages ran past its wall-clock watchdog; ``missing``
    names the neighbours (and the steps) it waited for."""

    def __init__(self, message: str, missing: dict[int, int]) -> None:
        super().__init__(message)
        self.missing = missing


class Mailbox:
    """The messages held of each neighbour, safe from any thread: the newest (older or repeated
    steps are refused as stale) and, by step, the last ``keep_steps`` (None: every step until
    ``forget_before``; lockstep, where a neighbour may run a step or two ahead)."""

    def __init__(self, neighbours: Iterable[int], keep_steps: int | None) -> None:
        self.keep_steps = keep_steps
        self._lock = threading.Lock()
        self._latest: dict[int, EstimateMessage] = {}
        self._history: dict[int, dict[int, EstimateMessage]] = {j: {} for j in neighbours}

    def put(self, label: int, msg: EstimateMessage) -> bool:
        """Hold ``msg`` of neighbour ``label``; False if it is stale (not newer than the newest)."""
        with self._lock:
            held = self._latest.get(label)
            if held is not None and msg.step <= held.step:
                return False
            self._latest[label] = msg
            held_steps = self._history[label]
            held_steps[msg.step] = msg
            if self.keep_steps is not None and len(held_steps) > self.keep_steps:
                del held_steps[next(iter(held_steps))]
            return True

    def newest(self, label: int) -> EstimateMessage | None:
        with self._lock:
            return self._latest.get(label)

    def at(self, label: int, step: int) -> EstimateMessage | None:
        with self._lock:
            return self._history[label].get(step)

    def missing(self, min_steps: dict[int, int]) -> dict[int, int]:
        """The entries of min_steps (label -> step) whose newest held message is older."""
        with self._lock:
            latest = self._latest
            return {j: k for j, k in min_steps.items() if (m := latest.get(j)) is None or m.step < k}

    def sent_at(self, labels: Iterable[int], step: int) -> dict[int, EstimateMessage | None]:
        with self._lock:
            return {j: self._history[j].get(step) for j in labels}

    def forget_before(self, step: int) -> None:
        """Drop the held steps below ``step`` (no later step can use them)."""
        with self._lock:
            for held_steps in self._history.values():
                for s in [s for s in held_steps if s < step]:
                    del held_steps[s]


class Receiver(Protocol):
    """What the lockstep waits need of the transport (bridge/bus/session.py ``BusSession``)."""

    closing: bool

    def drain(self, labels: Iterable[int]) -> None: ...

    def receive_one(self, label: int) -> None: ...


class LockstepInbox:
    """Lockstep: the wait for the messages step k needs and their whole-step delivery.

    ``mailbox`` holds what has been received, ``lost_now`` gives the neighbours whose token has
    gone (bridge/bus/presence.py), ``receiver`` takes samples in; ``absent``: per neighbour, the
    step windows in which it is scheduled to send nothing (sim/faults.py ``absent_steps``), so
    that no one waits for those.
    """

    def __init__(self, network: NetworkModel, label: int, neighbours: frozenset[int], dt_s: float,
                 absent: dict | None, mailbox: Mailbox, receiver: Receiver,
                 lost_now: Callable[[], set[int]], alive_now: Callable[[], set[int]]) -> None:
        self.network, self.label, self.neighbours, self.dt_s = network, label, neighbours, dt_s
        self.steps = StepInbox(network, label, neighbours, dt_s, absent)
        self.mailbox, self.receiver = mailbox, receiver
        self._lost_now, self._alive_now = lost_now, alive_now

    def collect(self, k: int, timeout_s: float, on_wait: Callable[[], None] | None = None) -> dict:
        """Each neighbour's newest message delivered by step k (None before the first).

        Waits until every neighbour that sends at step k - 1 has sent it. A neighbour whose
        token goes while this waits for it is gone from then on (``gone``): the step at which
        that is noticed is the first step that needs a message it never sent, so it does not
        depend on wall-clock timing. ``on_wait`` is called every ON_WAIT_PERIOD_S of waiting.
        Raises BusTimeout after timeout_s [s] of wall time (a dead or hung neighbour).
        """
        si, rx = self.steps, self.receiver
        deadline = time.monotonic() + timeout_s
        next_on_wait = time.monotonic() + ON_WAIT_PERIOD_S
        needed = si.needed(k)
        while True:
            rx.drain(needed)
            missing = self.mailbox.missing(needed)
            if missing:
                lost = self._lost_now()
                for j in [j for j in missing if j in lost and not self._awaiting_rejoin(j, k)]:
                    si.gone.add(j)
                    del missing[j]
                    log.warning("agent %d: neighbour %d is gone (its token went while step %d waited for it)",
                                self.label, j, k)
            if not missing:
                break
            now = time.monotonic()
            if now >= deadline or rx.closing:
                raise BusTimeout(f"agent {self.label}: step {k}: no message from neighbour(s) "
                                 f"{sorted(missing)} within {timeout_s:g} s", missing)
            if on_wait is not None and now >= next_on_wait:
                on_wait()
                next_on_wait = now + ON_WAIT_PERIOD_S
            rx.receive_one(next(iter(missing)))
            needed = si.needed(k)
        sent = self.mailbox.sent_at(needed, k - 1)  # advance(k) takes step k - 1 only
        self.mailbox.forget_before(k - 1)
        return dict(si.advance(k, lambda j, step: sent.get(j)))

    def _awaiting_rejoin(self, j: int, k: int) -> bool:
        """Neighbour j is scheduled to join again by step k - 1 (a restart after a kill) and its
        new process has not been heard yet: its token may not be up yet, so the old token's
        going says nothing."""
        held = self.mailbox.newest(j)
        return any(b <= k - 1 and (held is None or held.step < b) for a, b in self.steps.absent[j] if b < NEVER)

    def pace(self, k: int, timeout_s: float) -> bool:
        """For a vehicle whose agent is gone: wait until every neighbour scheduled to send at
        step k - 1 and still alive has sent it (the swarm's clock), False after timeout_s [s].
        Takes nothing in: a neighbour far ahead, done or dead does not hold it."""
        si, rx = self.steps, self.receiver
        deadline = time.monotonic() + timeout_s
        self.mailbox.forget_before(k - 1)  # no later step can use these
        while True:
            needed = si.needed(k)
            rx.drain(needed)
            alive = self._alive_now()
            behind = [j for j in self.mailbox.missing(needed) if j in alive]
            if not behind or time.monotonic() >= deadline or rx.closing:
                return not behind
            rx.receive_one(behind[0])

    def restart(self) -> None:
        """Start the whole-step delivery afresh from the next step (a replacement agent, so that
        what it holds at its join step does not depend on when its process came up)."""
        si = self.steps
        self.steps = StepInbox(self.network, self.label, self.neighbours, self.dt_s,
                               {j: si.absent[j] for j in si.neighbours})
        self.steps.gone = set(si.gone)

    def max_lag_steps(self) -> int:
        """How many steps late the emulated network can deliver a message."""
        return max((d.max_lag_steps for d in self.steps.deliveries.values()), default=0)

    @property
    def gone(self) -> set[int]:
        return set(self.steps.gone)

    @property
    def lost(self) -> dict[int, int]:
        """Sent messages the emulated network lost, by neighbour."""
        return dict(self.steps.lost)
