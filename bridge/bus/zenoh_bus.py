"""The Zenoh estimate bus: sessions, subscriptions and liveliness (DESIGN.md "Zenoh"); the
payload and the keys are bridge/bus/wire.py.

Reads: the estimates of this agent's neighbours (``formation/<swarm>/est/<label>``, and
``formation/<swarm>/leader`` when the leader, label 0, is a neighbour) and the liveliness
tokens ``formation/<swarm>/alive/*``.
Publishes: this agent's EstimateMessage each outer step (label 0 on the leader key, any other
label on its est key) and its own liveliness token ``formation/<swarm>/alive/<label>``.

Sessions
--------
``BusConfig`` describes one Zenoh session: peer mode (default) on explicit endpoints with
multicast and gossip scouting off, so two runs on one machine never see each other, or client
mode through a Zenoh router (``connect`` = the router's endpoint), which is how a swarm spans
machines. In peer mode Zenoh peers do not forward for each other: every pair of agents that
exchange messages must be connected directly. ``peer_mesh_configs(n)`` builds that full mesh on
loopback: each of the n sessions listens on its own free port and connects to all the others
(whichever starts second completes the link; failed connects are retried in the background).

``EstimateBus`` is one agent's view of the bus: it publishes its own messages, keeps the newest
message of each neighbour (older or repeated steps are dropped), drops and counts garbled or
foreign payloads without ever raising, and watches liveliness tokens so that a neighbour that
dies is noticed, logged and reported to ``on_neighbour_lost``.

Receiving without callbacks
---------------------------
Each neighbour's samples wait in a Zenoh ring channel of its own, and the thread that asks for
them (the agent's stepping thread: ``step_inbox``, ``latest``, ...) takes them out and handles
them itself. No Python callback runs on Zenoh's receive threads and no sample is handed from
thread to thread: measured with benchmarks/bench_zenoh_pingpong.py, a channel read by the
thread that waits cost 168 us of CPU per round trip where a callback that wakes it cost 263 us.
A thread that waits blocks in the channel of the first neighbour it still needs; a helper
thread ("waker") ends such a wait every ``WAKE_PERIOD_S``, or at once when a liveliness token
comes or goes, by putting a token known only to this bus on that neighbour's key, delivered to
this session only (``Locality.SESSION_LOCAL``: it never leaves the process). Liveliness
changes are read from their own channel by a thread of their own (they are rare).

Zenoh's lowlatency transport (measured in the same benchmark) is not used, for about 5% of
lockstep speed: a Python callback on its receive thread can deadlock against a ``put`` of the
same process (seen: a ping-pong hung); a session without it cannot connect to one with it (a
user's monitor); and in real time, after one agent of a peer mesh was killed, a delivery
between two live agents stalled for about 95 ms with it (2 runs in 3 of the real-time
kill-and-restart test, none in 3 without).
"""
from __future__ import annotations

import heapq
import json
import logging
import os
import threading
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Iterable

import zenoh

from agents.messages import EstimateMessage
from bridge.bus.wire import (PAYLOAD_REASONS, PayloadError, alive_key, check_label, check_swarm, decode_estimate,
                                  encode_estimate, label_from_alive_key, publish_key)
from bridge.swarm.ports import free_tcp_ports
from sim.faults import NEVER
from sim.network import NetworkModel, StepInbox

log = logging.getLogger(__name__)

# Reasons a received payload is dropped (keys of EstimateBus.dropped).
DROP_REASONS = PAYLOAD_REASONS + ("foreign_key", "time", "future", "stale", "delete",
                                  "callback_error")

# ---------------------------------------------------------------------------------------------
# Session configuration

_MODES = ("peer", "client")


def _check_endpoint(ep: str) -> str:
    proto, sep, addr = str(ep).partition("/")
    if not sep or not proto or not addr:
        raise ValueError(f"endpoint must look like 'tcp/127.0.0.1:7447', got {ep!r}")
    return str(ep)


@dataclass(frozen=True)
class BusConfig:
    """One Zenoh session of the estimate bus.

    Parameters
    ----------
    swarm_id : key namespace ``formation/<swarm_id>/...``; runs with different ids never mix.
    mode : "peer" (default; sessions connect to each other directly) or "client" (every
        message goes through the Zenoh router(s) in ``connect``).
    listen : endpoints this session listens on, e.g. ``("tcp/127.0.0.1:7450",)``; peer mode
        only (a client does not listen).
    connect : endpoints to connect to: the other peers, or the router(s) in client mode.
    multicast_scouting : discover peers by UDP multicast; off by default (no cross-talk).
    gossip_scouting : learn other peers' locators from connected peers; off by default, the
        explicit full mesh needs none.
    connect_retry_init_ms, connect_retry_max_ms : back-off of a connect whose peer is not up
        yet [ms], so the mesh completes soon after the last process starts.
    lease_ms : transport lease [ms]: how long a silent (hung, unplugged) peer is kept before
        its tokens are dropped. A peer whose process ends is noticed at once (the socket closes).
    tls_root_ca : path of the CA certificate that signed the router's (``tls/...`` endpoints;
        bridge/bus/certs.py makes one); None: no TLS.
    username, password : user/password authentication with the router (both or neither; read
        from a credentials file by the caller, bridge/bus/security.py; never shown in repr).
    """

    swarm_id: str
    mode: str = "peer"
    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = ()
    multicast_scouting: bool = False
    gossip_scouting: bool = False
    connect_retry_init_ms: int = 100
    connect_retry_max_ms: int = 1000
    lease_ms: int = 10000
    tls_root_ca: str | None = None
    username: str | None = None
    password: str | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        check_swarm(self.swarm_id)
        if self.mode not in _MODES:
            raise ValueError(f"mode must be one of {_MODES}, got {self.mode!r}")
        for name in ("listen", "connect"):
            value = getattr(self, name)
            if isinstance(value, str):
                raise ValueError(f"{name} must be a list of endpoints, got the string {value!r}")
            object.__setattr__(self, name, tuple(_check_endpoint(ep) for ep in value))
        if self.mode == "client":
            if not self.connect:
                raise ValueError("client mode needs the router's endpoint in connect")
            if self.listen:
                raise ValueError("a client does not listen: leave listen empty in client mode")
        if not 0 < self.connect_retry_init_ms <= self.connect_retry_max_ms:
            raise ValueError("need 0 < connect_retry_init_ms <= connect_retry_max_ms, got "
                             f"{self.connect_retry_init_ms}, {self.connect_retry_max_ms}")
        if not self.lease_ms > 0:
            raise ValueError(f"lease_ms must be > 0, got {self.lease_ms}")
        if (self.username is None) != (self.password is None):
            raise ValueError("username and password go together: give both or neither")
        if self.tls_root_ca is not None and not all(ep.startswith("tls/") for ep in self.listen + self.connect):
            raise ValueError(f"with tls_root_ca every endpoint must be tls/..., got {list(self.listen + self.connect)}")

    def to_zenoh_config(self):
        """The ``zenoh.Config`` of this session (no I/O)."""
        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps(self.mode))
        cfg.insert_json5("listen/endpoints", json.dumps(list(self.listen)))
        cfg.insert_json5("connect/endpoints", json.dumps(list(self.connect)))
        cfg.insert_json5("connect/retry", json.dumps({
            "period_init_ms": self.connect_retry_init_ms,
            "period_max_ms": self.connect_retry_max_ms,
            "period_increase_factor": 2,
        }))
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        cfg.insert_json5("scouting/gossip/enabled", json.dumps(self.gossip_scouting))
        # Peer mode otherwise waits scouting/delay (500 ms) in open() for connections to form.
        cfg.insert_json5("scouting/delay", "0")
        cfg.insert_json5("transport/link/tx/lease", json.dumps(self.lease_ms))
        if self.tls_root_ca is not None:
            cfg.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(self.tls_root_ca)))
        if self.username is not None:
            cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(self.username))
            cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(self.password))
        return cfg


def peer_mesh_configs(n: int, swarm_id: str, host: str = "127.0.0.1",
                      ports: Iterable[int] | None = None, **options) -> list[BusConfig]:
    """Configs of n peer sessions that form a full mesh on ``host``.

    Session i listens on ``tcp/<host>:<ports[i]>`` and connects to every other session's port,
    so any start order works: a connect to a session not up yet is retried in the background.
    ``ports`` defaults to n free ports (``free_tcp_ports``; another program could take one
    before Zenoh binds it, in which case ``EstimateBus.open`` fails naming the endpoint).
    ``options`` go to every BusConfig (e.g. ``lease_ms``). The swarm launcher gives config k to
    the agent of label k.
    """
    if n < 1:
        raise ValueError(f"a mesh needs at least one session, got n={n}")
    ports = list(ports) if ports is not None else free_tcp_ports(n, host)
    if len(ports) != n or len(set(ports)) != n:
        raise ValueError(f"need {n} distinct ports, got {ports}")
    eps = [f"tcp/{host}:{p}" for p in ports]
    return [BusConfig(swarm_id=swarm_id, mode="peer", listen=(eps[i],),
                      connect=tuple(e for j, e in enumerate(eps) if j != i), **options)
            for i in range(n)]


# ---------------------------------------------------------------------------------------------
# The bus

RECEIVE_CAPACITY = 256  # samples held per neighbour until read (lockstep: a neighbour is at most a step or two ahead)
WAKE_PERIOD_S = 0.2  # a thread blocked on a neighbour's channel looks at timeouts and liveliness this often
HISTORY_STEPS = 8  # real time: messages kept per neighbour, for ``get(label, step)`` (lockstep: see step_inbox)


class BusTimeout(RuntimeError):
    """A lockstep wait for neighbours' messages ran past its wall-clock watchdog; ``missing``
    names the neighbours (and the steps) it waited for."""

    def __init__(self, message: str, missing: dict[int, int]) -> None:
        super().__init__(message)
        self.missing = missing


class EstimateBus:
    """One agent's endpoint of the estimate bus.

    Parameters
    ----------
    config : the session (``BusConfig``).
    label : this agent's label (0 = leader).
    neighbours : labels whose messages this agent uses; only their keys are subscribed.
    on_neighbour_lost : called with the label when a neighbour that was alive disappears
        (from a Zenoh thread; keep it short, it must not block).
    dt_s : the outer step; given, a message whose t_s is more than a step from step * dt_s is
        refused (reason "time": the step index is the swarm's clock).
    clock, future_s : given, a message stamped more than future_s after clock() (the agent's sim
        time now) is refused (reason "future"): one forged step 2**62 cannot make every genuine
        message of that neighbour stale.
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
        (``sim.network.rejoin_steps``). Waits at most ``hold_timeout_s`` of wall time.

    Clock offset to the router: a Zenoh router stamps every sample it forwards with its own
    clock (hybrid logical clock, NTP64 since the Unix epoch). ``clock_offset_s`` is the smallest
    (this host's clock at receipt - the router's stamp) seen: this host's clock minus the
    router's, plus the fastest one-way delivery (well under a millisecond on a LAN). None until
    a stamped sample arrives (peer mode: never; there is no reference clock, nor a need on one
    machine).

    The constructor does no I/O; ``open()`` opens the session (or use ``with``).
    Attributes read under the bus's lock: ``dropped`` (Counter by reason, see DROP_REASONS),
    ``received`` (Counter of accepted messages by label), ``emulated_lost`` (Counter by label of
    messages the emulated network lost), ``alive`` (labels of the swarm whose liveliness token
    is seen, this agent excluded), ``lost`` (neighbours seen alive, then gone).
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
        self._cond = threading.Condition(threading.Lock())
        self._latest: dict[int, EstimateMessage] = {}  # lockstep: as received; real time: as delivered
        # step -> message, per neighbour: real time the last HISTORY_STEPS; lockstep every step
        # this agent may still need (pruned as it steps), for a neighbour may run ahead of it.
        self._history: dict[int, dict[int, EstimateMessage]] = {j: {} for j in self.neighbours}
        self._dropped: Counter = Counter()
        self._received: Counter = Counter()
        self._emulated_lost: Counter = Counter()
        self._alive: set[int] = set()
        self._appearances: Counter = Counter()  # label -> liveliness tokens seen come up (processes)
        self._lost: set[int] = set()
        self._holds: dict[int, list[tuple[int, int]]] = {}
        for step, reader, process in rejoin_holds:
            if not lockstep:
                raise ValueError("rejoin holds are for a lockstep bus")
            self._holds.setdefault(int(step), []).append((check_label(reader), int(process)))
        self.hold_timeout_s = hold_timeout_s
        self._session = None
        self._publisher = None
        self._entities: list = []
        self._subscribers: dict = {}  # label -> its subscriber, a ring channel read by the asking thread
        self._keys = {j: publish_key(config.swarm_id, j) for j in self.neighbours}
        self._wake_token = os.urandom(16)  # a wake-up sample's payload: no other sender can know it
        self._wake = threading.Event()
        self._blocked_on: int | None = None  # the neighbour whose channel a thread is blocked on
        self._threads: list[threading.Thread] = []
        self._closing = False
        self._step_inbox = None
        if lockstep:
            if dt_s is None:
                raise ValueError("a lockstep bus needs the outer step dt_s")
            self._step_inbox = StepInbox(self.network, self.label, self.neighbours, dt_s, absent)
        self._channels = {} if lockstep or self.network.clean else \
            {j: self.network.channel(j, self.label) for j in self.neighbours}
        self._delayed: list = []  # real time: (deliver at, seq, label, message), a heap
        self._delayed_seq = 0
        self._delivery_thread: threading.Thread | None = None
        self._wall_clock = wall_clock
        self._clock_offset_s: float | None = None

    # life cycle -------------------------------------------------------------------------------
    def open(self) -> "EstimateBus":
        """Open the session, subscribe to the neighbours, then declare this agent's token."""
        if self._session is not None:
            raise RuntimeError("bus already open")
        swarm = self.config.swarm_id
        try:
            self._session = zenoh.open(self.config.to_zenoh_config())
        except zenoh.ZError as exc:
            hint = ("; is the router up, and are its CA (TLS) and this agent's credentials right?"
                    if self.config.mode == "client" else "")
            raise RuntimeError(f"Zenoh session of agent {self.label} failed to open "
                               f"(mode {self.config.mode}, listen {list(self.config.listen)}, "
                               f"connect {list(self.config.connect)}): {exc}{hint}") from exc
        self._closing = False
        if self._channels:
            self._delivery_thread = threading.Thread(target=self._deliver_delayed, name=f"bus{self.label}-delay",
                                                     daemon=True)
            self._delivery_thread.start()
        try:
            s = self._session
            for j in sorted(self.neighbours):
                sub = s.declare_subscriber(self._keys[j], zenoh.handlers.RingChannel(RECEIVE_CAPACITY))
                self._subscribers[j] = sub
                self._entities.append(sub)
            alive = s.liveliness().declare_subscriber(f"formation/{swarm}/alive/*", zenoh.handlers.FifoChannel(1024),
                                                      history=True)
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
        return self

    def close(self) -> None:
        """Withdraw the token, undeclare everything and close the session (idempotent)."""
        self._closing = True
        with self._cond:
            self._cond.notify_all()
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
        if self._delivery_thread is not None:
            self._delivery_thread.join(timeout=1.0)
            self._delivery_thread = None
        threads, self._threads = self._threads, []
        for thread in threads:
            if thread is not threading.current_thread():
                thread.join(timeout=1.0)

    def __enter__(self) -> "EstimateBus":
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    @property
    def is_open(self) -> bool:
        return self._session is not None

    # publishing -------------------------------------------------------------------------------
    def publish(self, msg: EstimateMessage) -> None:
        """Publish this agent's message (label 0 on the leader key, others on their est key)."""
        if msg.label != self.label:
            raise ValueError(f"bus of agent {self.label} cannot publish a message of label {msg.label}")
        if self._publisher is None:
            raise RuntimeError("bus is not open")
        for reader, process in self._holds.get(msg.step, ()):
            self._await_process(reader, process, msg.step)
        self._publisher.put(encode_estimate(msg))

    def _await_process(self, label: int, process: int, step: int) -> None:
        """Lockstep: block until agent ``label``'s process number ``process`` is up (its token seen
        come up that many times); BusTimeout after hold_timeout_s."""
        deadline = time.monotonic() + self.hold_timeout_s
        with self._cond:
            while self._appearances[label] < process or label not in self._alive:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._closing:
                    raise BusTimeout(f"agent {self.label}: step {step}: the replacement of agent {label} (its "
                                     f"process {process}) did not come up within {self.hold_timeout_s:g} s",
                                     {label: step})
                self._cond.wait(min(remaining, 0.2))

    # receiving (the asking thread; module docstring "Receiving without callbacks") ------------
    def _drain(self, labels: Iterable[int]) -> None:
        """Handle every sample waiting in these neighbours' channels."""
        for j in labels:
            sub = self._subscribers.get(j)
            while sub is not None and not self._closing:
                try:
                    sample = sub.try_recv()
                except zenoh.ZError:  # the subscriber went with a closing session
                    return
                if sample is None:
                    break
                self._on_sample(j, sample)

    def _receive_one(self, label: int) -> None:
        """Block until neighbour ``label``'s next sample, or a wake-up (within WAKE_PERIOD_S, at
        once on a liveliness change or close), and handle it. Call without holding the lock."""
        sub = self._subscribers.get(label)
        if sub is None or self._closing:
            time.sleep(0.01)  # not open (or closing): nothing can come; the caller's deadline ends it
            return
        self._blocked_on = label
        try:
            sample = sub.recv()  # a signal's handler runs in here, and what it raises goes on up
        except zenoh.ZError:  # the channel closed with the session
            return
        finally:
            self._blocked_on = None
        self._on_sample(label, sample)

    def _wake_blocked(self) -> None:
        """Put the wake-up token on the key of the neighbour a thread is blocked on (this session
        only: it never reaches the network)."""
        j, session = self._blocked_on, self._session
        if j is None or session is None:
            return
        try:
            session.put(self._keys[j], self._wake_token, allowed_destination=zenoh.Locality.SESSION_LOCAL)
        except Exception:  # the session is closing
            pass

    def _run_waker(self) -> None:
        while not self._closing:
            self._wake.wait(WAKE_PERIOD_S)
            self._wake.clear()
            self._wake_blocked()

    def _read_liveliness(self, subscriber) -> None:
        while not self._closing:
            try:
                sample = subscriber.recv()
            except zenoh.ZError:  # the channel closed with the session
                return
            self._on_liveliness(sample)
            self._wake.set()

    def _drop(self, reason: str, detail: str) -> None:
        with self._cond:
            self._dropped[reason] += 1
        log.debug("agent %d dropped a message (%s): %s", self.label, reason, detail)

    def _on_sample(self, label: int, sample) -> None:
        try:
            key = str(sample.key_expr)
            if sample.kind != zenoh.SampleKind.PUT:
                self._drop("delete", key)
                return
            if key != self._keys.get(label):  # each subscriber is on one exact key (no wildcard)
                self._drop("foreign_key", f"key {key!r} on the subscriber of {label}")
                return
            data = sample.payload.to_bytes()
            if data == self._wake_token:
                return  # a wake-up of a blocked wait, not a message (_wake_blocked)
            try:
                msg = decode_estimate(data, expected_label=label)
            except PayloadError as exc:
                self._drop(exc.reason, f"{key}: {exc}")
                return
            if self.dt_s is not None and abs(msg.t_s - msg.step * self.dt_s) > self.dt_s * (1.0 + 1e-6):
                self._drop("time", f"{key}: step {msg.step} stamped t = {msg.t_s:g} s (outer step {self.dt_s:g} s)")
                return
            if self.clock is not None and msg.t_s > self.clock() + self.future_s:
                self._drop("future", f"{key}: stamped t = {msg.t_s:g} s, now {self.clock():g} s")
                return
            stamp = sample.timestamp
            if stamp is not None:  # the router's clock (module docstring of clock_offset_s)
                offset = self._wall_clock() - stamp.get_time_as_ntp64().as_secs_f64()
                with self._cond:
                    if self._clock_offset_s is None or offset < self._clock_offset_s:
                        self._clock_offset_s = offset
            channel = self._channels.get(label)
            if channel is None:
                self._accept(label, msg)
                return
            fate = channel.fate(msg.step)
            if fate.lost or self.network.cut(label, self.label, msg.t_s):
                with self._cond:
                    self._emulated_lost[label] += 1
                return
            delay = fate.delay_s + (max(channel.spec.delay_ms * 1e-3, self.dt_s or 0.0) if fate.held_back else 0.0)
            copies = 2 if fate.duplicated else 1
            if delay <= 0.0:
                for _ in range(copies):
                    self._accept(label, msg)
                return
            with self._cond:
                for _ in range(copies):
                    self._delayed_seq += 1
                    heapq.heappush(self._delayed, (time.monotonic() + delay, self._delayed_seq, label, msg))
                self._cond.notify_all()
        except Exception:  # a sample that breaks its handling is counted, never raised into the waiting thread
            log.exception("agent %d: error handling a sample", self.label)
            with self._cond:
                self._dropped["callback_error"] += 1

    def _accept(self, label: int, msg: EstimateMessage) -> None:
        with self._cond:
            held = self._latest.get(label)
            if held is not None and msg.step <= held.step:
                self._dropped["stale"] += 1
                return
            self._latest[label] = msg
            held_steps = self._history[label]
            held_steps[msg.step] = msg
            if not self.lockstep and len(held_steps) > HISTORY_STEPS:
                del held_steps[next(iter(held_steps))]
            self._received[label] += 1
            self._cond.notify_all()

    def _deliver_delayed(self) -> None:
        """Real time with a delaying network: hand each held message over when it is due."""
        while not self._closing:
            due = []
            with self._cond:
                now = time.monotonic()
                while self._delayed and self._delayed[0][0] <= now:
                    due.append(heapq.heappop(self._delayed))
                if not due:
                    wait = self._delayed[0][0] - now if self._delayed else 0.1
                    self._cond.wait(min(wait, 0.1))
            for _, _, label, msg in due:
                self._accept(label, msg)

    def _on_liveliness(self, sample) -> None:
        try:
            try:
                label = label_from_alive_key(self.config.swarm_id, str(sample.key_expr))
            except ValueError:
                return
            if label == self.label:
                return
            lost = False
            with self._cond:
                if sample.kind == zenoh.SampleKind.PUT:
                    if label not in self._alive:
                        self._alive.add(label)
                        self._appearances[label] += 1
                        self._lost.discard(label)
                        if label in self.neighbours:
                            log.info("agent %d: neighbour %d is alive", self.label, label)
                else:
                    if label in self._alive:
                        self._alive.discard(label)
                        if label in self.neighbours and not self._closing:
                            self._lost.add(label)
                            lost = True
                self._cond.notify_all()
            if lost:
                log.warning("agent %d: neighbour %d lost (its liveliness token disappeared)",
                            self.label, label)
                if self.on_neighbour_lost is not None:
                    self.on_neighbour_lost(label)
        except Exception:
            log.exception("agent %d: error handling a liveliness change", self.label)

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
        self._drain((label,))
        with self._cond:
            return self._latest.get(label)

    def get(self, label: int, step: int) -> EstimateMessage | None:
        """Neighbour ``label``'s message of exactly this step, if still held (the last
        HISTORY_STEPS are). Lockstep needs it: a neighbour may already have published step k
        when this agent computes step k from everyone's step k-1."""
        self._check_neighbour(label)
        self._drain((label,))
        with self._cond:
            return self._history[label].get(step)

    def wait_for(self, min_steps: dict[int, int], timeout_s: float) -> bool:
        """Block until each neighbour ``j`` in ``min_steps`` has a message with step >= min_steps[j].

        Returns False after ``timeout_s`` of wall time (a watchdog for dead or hung processes;
        sim-time timeouts belong to the caller) or when the bus is closed meanwhile.
        """
        for j in min_steps:
            self._check_neighbour(j)
        deadline = time.monotonic() + timeout_s

        while True:
            self._drain(min_steps)
            with self._cond:
                waiting = [j for j, k in min_steps.items() if (m := self._latest.get(j)) is None or m.step < k]
            if not waiting:
                return True
            if time.monotonic() >= deadline or self._closing:
                return False
            self._receive_one(waiting[0])

    def step_inbox(self, k: int, timeout_s: float, on_wait: Callable[[], None] | None = None) -> dict:
        """Lockstep: each neighbour's newest message delivered by step k (None before the first),
        the network emulated on whole steps (sim/network.py ``StepInbox``).

        Waits until every neighbour that sends at step k - 1 has sent it. A neighbour whose
        liveliness token goes while this waits for it is gone from then on (``gone``): the
        step at which that is noticed is the first step that needs a message it never sent, so
        it does not depend on wall-clock timing. ``on_wait`` is called every 0.2 s of waiting.
        Raises BusTimeout after timeout_s of wall time (a dead or hung neighbour).
        """
        si = self._step_inbox
        if si is None:
            raise RuntimeError("step_inbox is for a lockstep bus")
        deadline = time.monotonic() + timeout_s
        next_on_wait = time.monotonic() + WAKE_PERIOD_S
        needed = si.needed(k)
        while True:
            self._drain(needed)
            with self._cond:
                missing = {j: s for j, s in needed.items()
                           if (m := self._latest.get(j)) is None or m.step < s}
                for j in [j for j in missing if j in self._lost and not self._awaiting_rejoin(j, k)]:
                    si.gone.add(j)
                    del missing[j]
                    log.warning("agent %d: neighbour %d is gone (its token went while step %d waited for it)",
                                self.label, j, k)
            if not missing:
                break
            now = time.monotonic()
            if now >= deadline or self._closing:
                raise BusTimeout(f"agent {self.label}: step {k}: no message from neighbour(s) "
                                 f"{sorted(missing)} within {timeout_s:g} s", missing)
            if on_wait is not None and now >= next_on_wait:
                on_wait()
                next_on_wait = now + WAKE_PERIOD_S
            self._receive_one(next(iter(missing)))
            needed = si.needed(k)
        with self._cond:
            sent = {j: self._history[j].get(k - 1) for j in needed}  # advance(k) takes step k - 1 only
            for held_steps in self._history.values():  # what no later step can use
                for step in [step for step in held_steps if step < k - 1]:
                    del held_steps[step]
        newest = si.advance(k, lambda j, step: sent.get(j))
        with self._cond:
            for j, n in si.lost.items():
                self._emulated_lost[j] = n
        return dict(newest)

    def _awaiting_rejoin(self, j: int, k: int) -> bool:
        """Lockstep: neighbour j is scheduled to join again by step k - 1 (a restart after a
        kill) and its new process has not been heard yet: its token may not be up yet, so the
        old token's going says nothing (called under the lock)."""
        held = self._latest.get(j)
        return any(b <= k - 1 and (held is None or held.step < b) for a, b in self._step_inbox.absent[j]
                   if b < NEVER)

    def pace(self, k: int, timeout_s: float) -> bool:
        """Lockstep, for a vehicle whose agent is gone: wait until every neighbour scheduled to
        send at step k - 1 and still alive has sent it (the swarm's clock), False after
        timeout_s. Takes nothing in: a neighbour far ahead, done or dead does not hold it."""
        si = self._step_inbox
        deadline = time.monotonic() + timeout_s
        with self._cond:
            for held_steps in self._history.values():  # no later step can use these
                for step in [step for step in held_steps if step < k - 1]:
                    del held_steps[step]
        while True:
            needed = si.needed(k)
            self._drain(needed)
            with self._cond:
                behind = [j for j, s in needed.items()
                          if j in self._alive and ((m := self._latest.get(j)) is None or m.step < s)]
            if not behind or time.monotonic() >= deadline or self._closing:
                return not behind
            self._receive_one(behind[0])

    def restart_step_inbox(self) -> None:
        """Lockstep: start the whole-step delivery afresh from the next step (a replacement agent,
        so that what it holds at its join step does not depend on when its process came up)."""
        si = self._step_inbox
        self._step_inbox = StepInbox(self.network, self.label, self.neighbours, self.dt_s,
                                     {j: si.absent[j] for j in si.neighbours})
        self._step_inbox.gone = set(si.gone)

    def max_lag_steps(self) -> int:
        """Lockstep: how many steps late the emulated network can deliver a message."""
        si = self._step_inbox
        return max((d.max_lag_steps for d in si.deliveries.values()), default=0) if si is not None else 0

    @property
    def gone(self) -> set[int]:
        """Neighbours known gone: lockstep, noticed at a deterministic step (``step_inbox``); real
        time, as soon as their liveliness token went."""
        if self._step_inbox is not None:
            return set(self._step_inbox.gone)
        return self.lost

    def wait_alive(self, labels: Iterable[int], timeout_s: float) -> bool:
        """Block until every label's liveliness token is seen (any agent of the swarm)."""
        wanted = {check_label(j) for j in labels} - {self.label}
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not wanted <= self._alive:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._closing:
                    return False
                self._cond.wait(remaining)
            return True

    @property
    def clock_offset_s(self) -> float | None:
        """This host's clock minus the router's, plus the fastest delivery (class docstring)."""
        with self._cond:
            return self._clock_offset_s

    @property
    def dropped(self) -> Counter:
        self._drain(self.neighbours)
        with self._cond:
            return Counter(self._dropped)

    @property
    def received(self) -> Counter:
        self._drain(self.neighbours)
        with self._cond:
            return Counter(self._received)

    @property
    def emulated_lost(self) -> Counter:
        self._drain(self.neighbours)
        with self._cond:
            return Counter(self._emulated_lost)

    @property
    def alive(self) -> set[int]:
        with self._cond:
            return set(self._alive)

    @property
    def lost(self) -> set[int]:
        with self._cond:
            return set(self._lost)
