"""The Zenoh estimate bus of one agent (docs/design/zenoh.md): ``EstimateBus`` publishes this
agent's EstimateMessage each outer step and keeps its neighbours' newest messages; the payload
and the keys are bridge/bus/wire.py.

It composes one piece per job: the session and its threads (bridge/bus/session.py, settings in
bridge/bus/config.py), the admission checks each sample passes (bridge/bus/admission.py), the
messages held and the lockstep inbox (bridge/bus/inbox.py), the emulated network in real time
(bridge/bus/emulation.py), the liveliness record (bridge/bus/presence.py) and the counters
(bridge/bus/counters.py). Older or repeated steps are dropped, garbled or foreign payloads are
dropped and counted without ever raising, and a neighbour whose liveliness token goes is
noticed, logged and reported to ``on_neighbour_lost``.
"""
from __future__ import annotations

import logging
import time
from collections import Counter
from typing import Callable, Iterable

from agents.messages import EstimateMessage
from bridge.bus.admission import Refused, admit
from bridge.bus.config import BusConfig
from bridge.bus.counters import BusCounters
from bridge.bus.emulation import RealtimeNetwork
from bridge.bus.inbox import HISTORY_STEPS, LISTEN_POLL_S, BusTimeout, LockstepInbox, Mailbox
from bridge.bus.presence import Presence
from bridge.bus.session import BusSession
from bridge.bus.wire import check_label, encode_estimate
from sim.network import NetworkModel


log = logging.getLogger(__name__)


class EstimateBus:
    """One agent's endpoint of the estimate bus.

    Parameters
    ----------
    config : the session (``BusConfig``).
    label : this agent's label (0 = leader).
    neighbours : labels whose messages this agent uses; only their keys are subscribed.
    on_neighbour_lost : called with the label when a neighbour that was alive disappears
        (from a Zenoh thread; keep it short, it must not block).
    dt_s : the outer step [s]; given, a message whose t_s is more than a step from step * dt_s
        is refused (reason "time": the step index is the swarm's clock).
    clock, future_s : given, a message stamped more than future_s [s] after clock() (the
        agent's sim time now) is refused (reason "future").
    network : the emulated network (sim/network.py), applied here, on the receiving side, so
        that the agent cannot tell an emulated loss from a real one. Lockstep: on whole steps,
        through ``step_inbox``; real time: on wall-clock delivery (``latest``).
    lockstep : which of the two.
    absent : lockstep only: per neighbour, the step windows in which it is scheduled to send
        nothing (sim/faults.py ``absent_steps``), so that no one waits for those.
    wall_clock : this host's wall clock [unix s] (injectable: an agent emulating an offset host
        passes its shifted clock).
    rejoin_holds : lockstep only: (step, reader, process) triples: before publishing that step,
        wait until the reader's process number ``process`` is up (its liveliness token seen
        for the process-th time; a replacement declares its subscriptions before its token), so
        that a replacement joining mid-run receives the steps its join uses whenever it came up
        (``sim.network.rejoin_steps``). Waits at most ``hold_timeout_s`` [s] of wall time.

    The constructor does no I/O; ``open()`` opens the session (or use ``with``). Read from any
    thread: ``dropped`` (Counter by reason, see DROP_REASONS), ``received`` (Counter of accepted
    messages by label), ``emulated_lost`` (Counter by label of messages the emulated network
    lost), ``alive`` (labels of the swarm whose liveliness token is seen, this agent excluded),
    ``lost`` (neighbours seen alive, then gone), ``clock_offset_s`` (bridge/bus/counters.py).
    """

    def __init__(self, config: BusConfig, label: int, neighbours: Iterable[int],
                 on_neighbour_lost: Callable[[int], None] | None = None, *, dt_s: float | None = None,
                 clock: Callable[[], float] | None = None, future_s: float = 1.0,
                 network: NetworkModel | None = None, lockstep: bool = False, absent: dict | None = None,
                 wall_clock: Callable[[], float] = time.time, rejoin_holds=(), hold_timeout_s: float = 10.0) -> None:
        self.config = config
        self.label = check_label(label)
        nbrs = [check_label(j) for j in neighbours]
        if len(set(nbrs)) != len(nbrs):
            raise ValueError(f"neighbour labels repeat: {nbrs}")
        if self.label in nbrs:
            raise ValueError(f"agent {self.label} cannot be its own neighbour")
        self.neighbours = frozenset(nbrs)
        self.on_neighbour_lost = on_neighbour_lost
        self.dt_s = dt_s
        self.clock = clock
        self.future_s = future_s
        self.network = network or NetworkModel()
        self.lockstep = lockstep
        self._holds: dict[int, list[tuple[int, int]]] = {}
        for step, reader, process in rejoin_holds:
            if not lockstep:
                raise ValueError("rejoin holds are for a lockstep bus")
            self._holds.setdefault(int(step), []).append((check_label(reader), int(process)))
        self.hold_timeout_s = hold_timeout_s
        self._wall_clock = wall_clock
        self._counters = BusCounters()
        self._presence = Presence(self.label, self.neighbours, self._neighbour_lost)
        self._session = BusSession(config, self.label, self.neighbours, self._on_sample,
                                   lambda: self._counters.drop("callback_error"), self._presence.changed)
        self._mailbox = Mailbox(self.neighbours, None if lockstep else HISTORY_STEPS)
        self._lockstep: LockstepInbox | None = None
        if lockstep:
            if dt_s is None:
                raise ValueError("a lockstep bus needs the outer step dt_s")
            self._lockstep = LockstepInbox(self.network, self.label, self.neighbours, dt_s, absent, self._mailbox,
                                           self._session, lambda: self._presence.lost, lambda: self._presence.alive)
        self._realtime = None if lockstep or self.network.clean else RealtimeNetwork(
            self.network, self.label, self.neighbours, dt_s, self._accept, self._counters.lose)

    # life cycle -------------------------------------------------------------------------------
    def open(self) -> "EstimateBus":
        """Open the session, subscribe to the neighbours, then declare this agent's token."""
        if self._session.is_open:
            raise RuntimeError("bus already open")
        self._presence.open()
        self._session.open()
        if self._realtime is not None:
            self._realtime.start(f"bus{self.label}-delay")
        return self

    def close(self) -> None:
        """Withdraw the token, undeclare everything and close the session (idempotent)."""
        self._presence.close()
        if self._realtime is not None:
            self._realtime.stop()
        self._session.close()

    def __enter__(self) -> "EstimateBus":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._session.is_open

    # publishing -------------------------------------------------------------------------------
    def publish(self, msg: EstimateMessage) -> None:
        """Publish this agent's message (label 0 on the leader key, others on their est key)."""
        if msg.label != self.label:
            raise ValueError(f"bus of agent {self.label} cannot publish a message of label {msg.label}")
        if not self._session.is_open:
            raise RuntimeError("bus is not open")
        for reader, process in self._holds.get(msg.step, ()):
            if not self._presence.wait_process(reader, process, self.hold_timeout_s):
                raise BusTimeout(f"agent {self.label}: step {msg.step}: the replacement of agent {reader} (its "
                                 f"process {process}) did not come up within {self.hold_timeout_s:g} s",
                                 {reader: msg.step})
        self._session.put(encode_estimate(msg))

    # receiving (the asking thread: bridge/bus/session.py "Receiving without callbacks") --------
    def _on_sample(self, label: int, key: str, is_put: bool, data: bytes, stamp_s: float | None) -> None:
        try:
            msg = admit(label, key, self._session.keys[label], is_put, data, dt_s=self.dt_s,
                        now_s=None if self.clock is None else self.clock(), future_s=self.future_s)
        except Refused as exc:
            self._counters.drop(exc.reason)
            log.debug("agent %d dropped a message (%s): %s", self.label, exc.reason, exc)
            return
        if stamp_s is not None:
            self._counters.stamp(self._wall_clock(), stamp_s)
        if self._realtime is None:
            self._accept(label, msg)
        else:
            self._realtime.receive(label, msg)

    def _accept(self, label: int, msg: EstimateMessage) -> None:
        if self._mailbox.put(label, msg):
            self._counters.accept(label)
        else:
            self._counters.drop("stale")

    def _neighbour_lost(self, label: int) -> None:
        if self.on_neighbour_lost is not None:
            self.on_neighbour_lost(label)

    # queries (any thread) ---------------------------------------------------------------------
    def _check_neighbour(self, label: int) -> int:
        if label not in self.neighbours:
            raise ValueError(f"{label} is not a neighbour of agent {self.label} "
                             f"(neighbours {sorted(self.neighbours)})")
        return label

    def latest(self, label: int) -> EstimateMessage | None:
        """The newest message held from neighbour ``label`` (None before the first): in real time
        the newest the (emulated) network delivered; in lockstep the newest received."""
        self._check_neighbour(label)
        self._session.drain((label,))
        return self._mailbox.newest(label)

    def get(self, label: int, step: int) -> EstimateMessage | None:
        """Neighbour ``label``'s message of exactly this step, if still held (the last
        HISTORY_STEPS are). Lockstep needs it: a neighbour may already have published step k
        when this agent computes step k from everyone's step k-1."""
        self._check_neighbour(label)
        self._session.drain((label,))
        return self._mailbox.at(label, step)

    def wait_for(self, min_steps: dict[int, int], timeout_s: float) -> bool:
        """Block until each neighbour ``j`` in ``min_steps`` has a message with step >= min_steps[j].

        Returns False after ``timeout_s`` of wall time (a watchdog for dead or hung processes;
        sim-time timeouts belong to the caller) or when the bus is closed meanwhile.
        """
        for j in min_steps:
            self._check_neighbour(j)
        deadline = time.monotonic() + timeout_s
        while True:
            self._session.drain(min_steps)
            waiting = self._mailbox.missing(min_steps)
            if not waiting:
                return True
            if time.monotonic() >= deadline or self._session.closing:
                return False
            self._session.receive_one(next(iter(waiting)))

    def _lockstep_inbox(self, what: str) -> LockstepInbox:
        if self._lockstep is None:
            raise RuntimeError(f"{what} is for a lockstep bus")
        return self._lockstep

    def step_inbox(self, k: int, timeout_s: float, on_wait: Callable[[], None] | None = None) -> dict:
        """Lockstep: each neighbour's newest message delivered by step k (None before the first),
        the network emulated on whole steps (bridge/bus/inbox.py ``LockstepInbox.collect``).
        Raises BusTimeout after timeout_s of wall time (a dead or hung neighbour)."""
        inbox = self._lockstep_inbox("step_inbox")
        newest = inbox.collect(k, timeout_s, on_wait)
        self._counters.set_lost(inbox.lost)
        return newest

    def pace(self, k: int, timeout_s: float) -> bool:
        """Lockstep, for a vehicle whose agent is gone: wait until every neighbour scheduled to
        send at step k - 1 and still alive has sent it, False after timeout_s."""
        return self._lockstep_inbox("pace").pace(k, timeout_s)

    def restart_step_inbox(self) -> None:
        """Lockstep: start the whole-step delivery afresh from the next step (a replacement agent)."""
        self._lockstep_inbox("restart_step_inbox").restart()

    def max_lag_steps(self) -> int:
        """Lockstep: how many steps late the emulated network can deliver a message."""
        return self._lockstep.max_lag_steps() if self._lockstep is not None else 0

    @property
    def gone(self) -> set[int]:
        """Neighbours known gone: lockstep, noticed at a deterministic step (``step_inbox``); real
        time, as soon as their liveliness token went."""
        if self._lockstep is not None:
            return self._lockstep.gone
        return self.lost

    def wait_alive(self, labels: Iterable[int], timeout_s: float) -> bool:
        """Block until every label's liveliness token is seen (any agent of the swarm)."""
        return self._presence.wait_alive({check_label(j) for j in labels}, timeout_s)

    def listen(self, duration_s: float) -> None:
        """Spend ``duration_s`` of wall time handling the neighbours' samples as they arrive (a
        poll every LISTEN_POLL_S): what an agent does instead of sleeping before its first step,
        so that the router stamps it checks its clock by (``clock_offset_s``) are taken within a
        poll of their arrival, not when a later step drains them."""
        deadline = time.monotonic() + max(duration_s, 0.0)
        while True:
            self._session.drain(self.neighbours)
            left = deadline - time.monotonic()
            if left <= 0.0:
                return
            time.sleep(min(LISTEN_POLL_S, left))

    @property
    def clock_offset_s(self) -> float | None:
        """This host's clock minus the router's, plus the fastest delivery (bridge/bus/counters.py)."""
        return self._counters.clock_offset_s

    @property
    def dropped(self) -> Counter:
        self._session.drain(self.neighbours)
        return self._counters.dropped

    @property
    def received(self) -> Counter:
        self._session.drain(self.neighbours)
        return self._counters.received

    @property
    def emulated_lost(self) -> Counter:
        self._session.drain(self.neighbours)
        return self._counters.emulated_lost

    @property
    def alive(self) -> set[int]:
        return self._presence.alive

    @property
    def lost(self) -> set[int]:
        return self._presence.lost
