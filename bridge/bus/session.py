"""The Zenoh session and transport of one agent's estimate bus (docs/design/zenoh.md): the
session, a subscriber per neighbour, the publisher, the liveliness token and subscriber, and
the threads that read tokens and end blocked waits.

Reads: the estimates of this agent's neighbours (``formation/<swarm>/est/<label>``, and
``formation/<swarm>/leader`` when the leader, label 0, is a neighbour) and the liveliness
tokens ``formation/<swarm>/alive/*``. Publishes: this agent's payloads (label 0 on the leader
key, any other label on its est key) and its own token ``formation/<swarm>/alive/<label>``.

Receiving without callbacks
---------------------------
Each neighbour's samples wait in a Zenoh ring channel of its own, and the thread that asks for
them (the agent's stepping thread) takes them out and handles them itself (``drain``,
``receive_one``): no Python callback runs on Zenoh's receive threads and no sample is handed
from thread to thread, which costs less CPU per message than a callback that wakes the waiting
thread (docs/results/zenoh-bus.md). A thread that waits blocks in the channel of the first
neighbour it still needs; a helper thread ("waker") ends such a wait every ``WAKE_PERIOD_S``,
or at once when a liveliness token comes or goes, by putting a token known only to this bus on
that neighbour's key, delivered to this session only (``Locality.SESSION_LOCAL``: it never
leaves the process). Liveliness changes are read from their own channel by a thread of their
own (they are rare).

Zenoh's lowlatency transport is not used: a Python callback on its receive thread can deadlock
against a ``put`` of the same process, a session without it cannot connect to one with it (a
user's monitor), and in real time it stalled deliveries between live agents after one agent of
a peer mesh was killed (docs/results/zenoh-bus.md).
"""
from __future__ import annotations

import logging
import os
import threading
import time
from typing import Callable, Iterable

import zenoh

from bridge.bus.config import BusConfig
from bridge.bus.wire import alive_key, label_from_alive_key, publish_key

log = logging.getLogger(__name__)

RECEIVE_CAPACITY = 256  # samples held per neighbour until read (lockstep: a neighbour is at most a step or two ahead)
LIVELINESS_CAPACITY = 1024  # liveliness changes held until the reader thread takes them
WAKE_PERIOD_S = 0.2  # a thread blocked on a neighbour's channel looks at timeouts and liveliness this often
WAKE_TOKEN_BYTES = 16  # a wake-up sample's random payload: no other sender can know it
CLOSED_WAIT_S = 0.01  # a wait on a bus not open sleeps this long (nothing can come)
JOIN_TIMEOUT_S = 1.0  # close() waits this long for each of its threads

# on_sample(label, key, is_put, payload, router stamp [unix s] or None)
SampleHandler = Callable[[int, str, bool, bytes, "float | None"], None]


class BusSession:
    """One agent's Zenoh session: ``open`` subscribes to the neighbours, then declares the
    token; each sample of neighbour j goes to ``on_sample`` on the thread that drains or waits
    for it (a sample whose handling raises is logged and reported to ``on_error``); each token
    change goes to ``on_presence(label, up)`` from the liveliness thread."""

    def __init__(self, config: BusConfig, label: int, neighbours: frozenset[int], on_sample: SampleHandler,
                 on_error: Callable[[], None], on_presence: Callable[[int, bool], None]) -> None:
        self.config, self.label, self.neighbours = config, label, neighbours
        self._on_sample, self._on_error, self._on_presence = on_sample, on_error, on_presence
        self.keys = {j: publish_key(config.swarm_id, j) for j in neighbours}
        self._wake_token = os.urandom(WAKE_TOKEN_BYTES)
        self._wake = threading.Event()
        self._blocked_on: int | None = None  # the neighbour whose channel a thread is blocked on
        self._session = None
        self._publisher = None
        self._entities: list = []
        self._subscribers: dict = {}  # label -> its subscriber, a ring channel read by the asking thread
        self._threads: list[threading.Thread] = []
        self.closing = False

    @property
    def is_open(self) -> bool:
        return self._session is not None

    def open(self) -> None:
        if self._session is not None:
            raise RuntimeError("bus already open")
        cfg, swarm = self.config, self.config.swarm_id
        try:
            self._session = zenoh.open(cfg.to_zenoh_config())
        except zenoh.ZError as exc:
            hint = ("; is the router up, and are its CA (TLS) and this agent's credentials right?"
                    if cfg.mode == "client" else "")
            raise RuntimeError(f"Zenoh session of agent {self.label} failed to open "
                               f"(mode {cfg.mode}, listen {list(cfg.listen)}, "
                               f"connect {list(cfg.connect)}): {exc}{hint}") from exc
        self.closing = False
        try:
            s = self._session
            for j in sorted(self.neighbours):
                sub = s.declare_subscriber(self.keys[j], zenoh.handlers.RingChannel(RECEIVE_CAPACITY))
                self._subscribers[j] = sub
                self._entities.append(sub)
            alive = s.liveliness().declare_subscriber(f"formation/{swarm}/alive/*",
                                                      zenoh.handlers.FifoChannel(LIVELINESS_CAPACITY), history=True)
            self._entities.append(alive)
            for target, name in ((lambda: self._read_liveliness(alive), "alive"), (self._run_waker, "waker")):
                thread = threading.Thread(target=target, name=f"bus{self.label}-{name}", daemon=True)
                thread.start()
                self._threads.append(thread)
            self._publisher = s.declare_publisher(
                publish_key(swarm, self.label), congestion_control=zenoh.CongestionControl.BLOCK,
                reliability=zenoh.Reliability.RELIABLE, express=True)
            self._entities.append(self._publisher)
            self._entities.append(s.liveliness().declare_token(alive_key(swarm, self.label)))
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Withdraw the token, undeclare everything, close the session and end the threads."""
        self.closing = True
        self._wake.set()
        self._wake_blocked()
        entities, self._entities = self._entities, []
        self._subscribers = {}
        for ent in reversed(entities):  # the token first: its going wakes the liveliness reader
            try:
                ent.undeclare()
            except Exception:  # already gone with the session, or a thread is blocked in its recv()
                pass  # (the session's close below ends that recv())
        self._publisher = None
        if self._session is not None:
            session, self._session = self._session, None
            session.close()
        threads, self._threads = self._threads, []
        for thread in threads:
            if thread is not threading.current_thread():
                thread.join(timeout=JOIN_TIMEOUT_S)

    def put(self, payload: bytes) -> None:
        if self._publisher is None:
            raise RuntimeError("bus is not open")
        self._publisher.put(payload)

    # receiving (the asking thread) ------------------------------------------------------------
    def drain(self, labels: Iterable[int]) -> None:
        """Handle every sample waiting in these neighbours' channels."""
        for j in labels:
            sub = self._subscribers.get(j)
            while sub is not None and not self.closing:
                try:
                    sample = sub.try_recv()
                except zenoh.ZError:  # the subscriber went with a closing session
                    return
                if sample is None:
                    break
                self._handle(j, sample)

    def receive_one(self, label: int) -> None:
        """Block until neighbour ``label``'s next sample, or a wake-up (within WAKE_PERIOD_S, at
        once on a liveliness change or close), and handle it."""
        sub = self._subscribers.get(label)
        if sub is None or self.closing:
            time.sleep(CLOSED_WAIT_S)  # not open (or closing): nothing can come; the caller's deadline ends it
            return
        self._blocked_on = label
        try:
            sample = sub.recv()  # a signal's handler runs in here, and what it raises goes on up
        except zenoh.ZError:  # the channel closed with the session
            return
        finally:
            self._blocked_on = None
        self._handle(label, sample)

    def _handle(self, label: int, sample) -> None:
        try:
            data = sample.payload.to_bytes()
            if data == self._wake_token:
                return  # a wake-up of a blocked wait, not a message (_wake_blocked)
            stamp = sample.timestamp  # the router's clock (bridge/bus/counters.py)
            self._on_sample(label, str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT, data,
                            None if stamp is None else stamp.get_time_as_ntp64().as_secs_f64())
        except Exception:  # a sample that breaks its handling is counted, never raised into the waiting thread
            log.exception("agent %d: error handling a sample", self.label)
            self._on_error()

    # the helper threads -----------------------------------------------------------------------
    def _wake_blocked(self) -> None:
        """Put the wake-up token on the key of the neighbour a thread is blocked on (this session
        only: it never reaches the network)."""
        j, session = self._blocked_on, self._session
        if j is None or session is None:
            return
        try:
            session.put(self.keys[j], self._wake_token, allowed_destination=zenoh.Locality.SESSION_LOCAL)
        except Exception:  # the session is closing
            pass

    def _run_waker(self) -> None:
        while not self.closing:
            self._wake.wait(WAKE_PERIOD_S)
            self._wake.clear()
            self._wake_blocked()

    def _read_liveliness(self, subscriber) -> None:
        swarm = self.config.swarm_id
        while not self.closing:
            try:
                sample = subscriber.recv()
            except zenoh.ZError:  # the channel closed with the session
                return
            try:
                try:
                    label = label_from_alive_key(swarm, str(sample.key_expr))
                except ValueError:
                    label = None
                if label is not None:
                    self._on_presence(label, sample.kind == zenoh.SampleKind.PUT)
            except Exception:
                log.exception("agent %d: error handling a liveliness change", self.label)
            self._wake.set()
