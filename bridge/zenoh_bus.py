"""The Zenoh estimate bus: keys, the wire payload of EstimateMessage, sessions (DESIGN.md "Zenoh").

Reads: the estimates of this agent's neighbours (``formation/<swarm>/est/<label>``, and
``formation/<swarm>/leader`` when the leader, label 0, is a neighbour) and the liveliness
tokens ``formation/<swarm>/alive/*``.
Publishes: this agent's EstimateMessage each outer step (label 0 on the leader key, any other
label on its est key) and its own liveliness token ``formation/<swarm>/alive/<label>``.

Wire payload, version 1 (``PAYLOAD_VERSION``), little-endian, no padding, 190 bytes
---------------------------------------------------------------------------------
======  ======  =========  ===========================================================
offset  bytes   type       field
======  ======  =========  ===========================================================
0       3       bytes      magic ``b"FMN"``
3       1       u8         version = 1
4       2       u16        label (0 = leader, 1..N followers); must match the key's label
6       8       i64        step: outer step index, >= -1 (the initial publication is -1)
14      8       f64        t_s: sim time [s] the values hold at (DESIGN.md "Time")
22      168     21 x f64   the vectors of ``agents.messages.FIELDS_3``, in that order,
                           3 components each (x East, y North, z Up: ENU inertial frame):
                           p_est_m [m], p_est_rate_mps [m/s], v_est_mps [m/s],
                           v_est_rate_mps2 [m/s^2], p_m [m], v_mps [m/s], a_mps2 [m/s^2]
======  ======  =========  ===========================================================

Version 2 is version 1 (with version = 2) followed by the plan of the pipelined observer
exchange (agents/observer.py): at offset 190 a u16 count n (1..600), then n f64, the planned
rates (M steps x position and velocity x 3 axes). A message without a plan goes as version 1.

Every number must be finite. ``encode_estimate`` and ``decode_estimate`` are the only code that
writes or reads this layout; ``decode_estimate`` raises ``PayloadError`` (a ValueError whose
``reason`` is one of ``PAYLOAD_REASONS``) naming what is wrong. A change of layout bumps the
version; a receiver refuses versions it does not know.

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
foreign payloads without ever raising in a Zenoh callback, and watches liveliness tokens so that
a neighbour that dies is noticed, logged and reported to ``on_neighbour_lost``.

Ordering guarantee used by the lockstep agent: ``open()`` declares the subscribers before the
liveliness token, and Zenoh keeps declaration order on a link, so once another agent sees this
agent's token (``wait_alive``) its publications reach this agent's subscribers.
"""
from __future__ import annotations

import json
import logging
import math
import socket
import struct
import threading
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Callable, Iterable

import numpy as np
import zenoh

from agents.messages import FIELDS_3, EstimateMessage

log = logging.getLogger(__name__)

PAYLOAD_MAGIC = b"FMN"
PAYLOAD_VERSION = 1
PAYLOAD_VERSION_PLAN = 2  # version 1 plus the pipelined exchange's plan
_HEADER = struct.Struct("<3sBHqd")
_BODY = struct.Struct(f"<{3 * len(FIELDS_3)}d")
PAYLOAD_SIZE = _HEADER.size + _BODY.size  # 190 bytes for version 1
_PLAN_COUNT = struct.Struct("<H")
PLAN_MAX = 600
LABEL_MAX = 0xFFFF
STEP_MIN = -1

# Reasons a received payload is dropped (keys of EstimateBus.dropped).
PAYLOAD_REASONS = ("length", "magic", "version", "label", "step", "non_finite", "invalid")
DROP_REASONS = PAYLOAD_REASONS + ("foreign_key", "not_neighbour", "stale", "delete", "callback_error")

_KEY_FORBIDDEN = set("/*$?#@ ")


class PayloadError(ValueError):
    """A received payload is not a valid EstimateMessage; ``reason`` is one of PAYLOAD_REASONS."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


# ---------------------------------------------------------------------------------------------
# Payload

def encode_estimate(msg: EstimateMessage) -> bytes:
    """The version-1 wire payload of ``msg`` (layout in the module docstring)."""
    if not 0 <= msg.label <= LABEL_MAX:
        raise ValueError(f"label must be in 0..{LABEL_MAX}, got {msg.label}")
    if not STEP_MIN <= msg.step <= 2**63 - 1:
        raise ValueError(f"step must be >= {STEP_MIN} and fit in int64, got {msg.step}")
    if not msg.plan:
        return _HEADER.pack(PAYLOAD_MAGIC, PAYLOAD_VERSION, msg.label, msg.step, msg.t_s) + _BODY.pack(*msg.flat)
    if len(msg.plan) > PLAN_MAX:
        raise ValueError(f"plan of {len(msg.plan)} values exceeds {PLAN_MAX}")
    return (_HEADER.pack(PAYLOAD_MAGIC, PAYLOAD_VERSION_PLAN, msg.label, msg.step, msg.t_s) + _BODY.pack(*msg.flat)
            + _PLAN_COUNT.pack(len(msg.plan)) + struct.pack(f"<{len(msg.plan)}d", *msg.plan))


def decode_estimate(data: bytes | bytearray | memoryview, expected_label: int | None = None) -> EstimateMessage:
    """Parse a version-1 payload; ``expected_label`` is the label of the key it arrived on.

    Raises
    ------
    PayloadError
        naming the problem: wrong length, magic or version, a label that does not match the
        key, a step below -1, the first non-finite field (``t_s`` or e.g. ``v_mps[2]``), or
        anything else EstimateMessage refuses (reason "invalid").
    """
    data = bytes(data)
    versions = (PAYLOAD_VERSION, PAYLOAD_VERSION_PLAN)
    if len(data) >= 4 and data[:3] == PAYLOAD_MAGIC and data[3] not in versions:
        raise PayloadError("version", f"payload version {data[3]} unknown (expected one of {versions})")
    plan_n = 0
    if len(data) >= 4 and data[:3] == PAYLOAD_MAGIC and data[3] == PAYLOAD_VERSION_PLAN:
        if len(data) < PAYLOAD_SIZE + _PLAN_COUNT.size:
            raise PayloadError("length", f"payload length {len(data)} bytes, too short for version 2")
        (plan_n,) = _PLAN_COUNT.unpack_from(data, PAYLOAD_SIZE)
        expected = PAYLOAD_SIZE + _PLAN_COUNT.size + 8 * plan_n
        if not 1 <= plan_n <= PLAN_MAX or len(data) != expected:
            raise PayloadError("length", f"payload length {len(data)} bytes with a plan of {plan_n} values, "
                                         f"expected {expected} (plan 1..{PLAN_MAX})")
    elif len(data) != PAYLOAD_SIZE:
        raise PayloadError("length", f"payload length {len(data)} bytes, expected {PAYLOAD_SIZE}")
    magic, version, label, step, t_s = _HEADER.unpack_from(data, 0)
    if magic != PAYLOAD_MAGIC:
        raise PayloadError("magic", f"payload magic {magic!r}, expected {PAYLOAD_MAGIC!r}")
    if expected_label is not None and label != expected_label:
        raise PayloadError("label", f"payload label {label} does not match the key's label {expected_label}")
    if step < STEP_MIN:
        raise PayloadError("step", f"payload step {step} is below {STEP_MIN}")
    if not math.isfinite(t_s):
        raise PayloadError("non_finite", f"payload field t_s is not finite ({t_s})")
    values = _BODY.unpack_from(data, _HEADER.size)
    if not math.isfinite(sum(values)):  # NaN and inf survive the sum (so may huge finite values)
        for i, x in enumerate(values):
            if not math.isfinite(x):
                raise PayloadError("non_finite", f"payload field {FIELDS_3[i // 3]}[{i % 3}] is not finite ({x})")
    plan = struct.unpack_from(f"<{plan_n}d", data, PAYLOAD_SIZE + _PLAN_COUNT.size) if plan_n else ()
    if plan_n and not math.isfinite(sum(plan)):
        raise PayloadError("non_finite", "payload field plan is not finite")
    try:
        return EstimateMessage.from_flat(label, step, t_s, values, None, plan)
    except ValueError as exc:  # whatever else the schema refuses
        raise PayloadError("invalid", f"payload refused by EstimateMessage: {exc}") from exc


# ---------------------------------------------------------------------------------------------
# Keys

def _check_swarm(swarm: str) -> str:
    if not isinstance(swarm, str) or not swarm or _KEY_FORBIDDEN & set(swarm):
        raise ValueError(f"swarm id must be a non-empty key chunk without any of '/*$?#@ ', got {swarm!r}")
    return swarm


def _check_label(label: int) -> int:
    if isinstance(label, bool) or not isinstance(label, (int, np.integer)) or not 0 <= label <= LABEL_MAX:
        raise ValueError(f"label must be an integer in 0..{LABEL_MAX}, got {label!r}")
    return int(label)


def leader_key(swarm: str) -> str:
    """``formation/<swarm>/leader``: the leader's (label 0) state."""
    return f"formation/{_check_swarm(swarm)}/leader"


def estimate_key(swarm: str, label: int) -> str:
    """``formation/<swarm>/est/<label>`` for a follower (label >= 1)."""
    if _check_label(label) == 0:
        raise ValueError("the leader (label 0) publishes on leader_key, not on an est key")
    return f"formation/{_check_swarm(swarm)}/est/{label}"


def publish_key(swarm: str, label: int) -> str:
    """Where ``label`` publishes its EstimateMessage: the leader key for 0, its est key otherwise."""
    return leader_key(swarm) if _check_label(label) == 0 else estimate_key(swarm, label)


def alive_key(swarm: str, label: int) -> str:
    """``formation/<swarm>/alive/<label>``: the liveliness token of agent ``label``."""
    return f"formation/{_check_swarm(swarm)}/alive/{_check_label(label)}"


def _parse_label(text: str) -> int:
    if not text.isdigit() or (len(text) > 1 and text[0] == "0"):
        raise ValueError(f"label chunk {text!r} is not a canonical decimal integer")
    return _check_label(int(text))


def label_from_key(swarm: str, key: str) -> int:
    """The publisher's label from a message key of ``swarm`` (leader key -> 0).

    Raises ValueError for any other key: another swarm, an alive key, ``est/0``, a bad label.
    """
    prefix = f"formation/{_check_swarm(swarm)}/"
    key = str(key)
    if not key.startswith(prefix):
        raise ValueError(f"key {key!r} is not in swarm {swarm!r}")
    rest = key[len(prefix):]
    if rest == "leader":
        return 0
    kind, _, tail = rest.partition("/")
    if kind != "est" or "/" in tail:
        raise ValueError(f"key {key!r} is not an estimate or leader key")
    label = _parse_label(tail)
    if label == 0:
        raise ValueError(f"key {key!r}: the leader publishes on {leader_key(swarm)!r}")
    return label


def label_from_alive_key(swarm: str, key: str) -> int:
    """The label of a liveliness token key ``formation/<swarm>/alive/<label>``."""
    prefix = f"formation/{_check_swarm(swarm)}/alive/"
    key = str(key)
    if not key.startswith(prefix) or "/" in key[len(prefix):]:
        raise ValueError(f"key {key!r} is not an alive key of swarm {swarm!r}")
    return _parse_label(key[len(prefix):])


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

    def __post_init__(self) -> None:
        _check_swarm(self.swarm_id)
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
        return cfg


def free_tcp_ports(n: int, host: str = "127.0.0.1") -> list[int]:
    """n distinct TCP ports that were free on ``host`` a moment ago (bound to port 0 together)."""
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind((host, 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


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

HISTORY_STEPS = 8  # messages kept per neighbour, for ``get(label, step)``


class EstimateBus:
    """One agent's endpoint of the estimate bus.

    Parameters
    ----------
    config : the session (``BusConfig``).
    label : this agent's label (0 = leader).
    neighbours : labels whose messages this agent uses; only their keys are subscribed.
    on_neighbour_lost : called with the label when a neighbour that was alive disappears
        (from a Zenoh thread; keep it short, it must not block).

    The constructor does no I/O; ``open()`` opens the session (or use ``with``).
    Attributes read under the bus's lock: ``dropped`` (Counter by reason, see DROP_REASONS),
    ``received`` (Counter of accepted messages by label), ``alive`` (labels of the swarm whose
    liveliness token is seen, this agent excluded), ``lost`` (neighbours seen alive, then gone).
    """

    def __init__(self, config: BusConfig, label: int, neighbours: Iterable[int],
                 on_neighbour_lost: Callable[[int], None] | None = None) -> None:
        self.config = config
        self.label = _check_label(label)
        nbrs = [_check_label(j) for j in neighbours]
        if len(set(nbrs)) != len(nbrs):
            raise ValueError(f"neighbour labels repeat: {nbrs}")
        if self.label in nbrs:
            raise ValueError(f"agent {self.label} cannot be its own neighbour")
        self.neighbours = frozenset(nbrs)
        self.on_neighbour_lost = on_neighbour_lost
        self._cond = threading.Condition(threading.Lock())
        self._latest: dict[int, EstimateMessage] = {}
        self._history: dict[int, deque] = {j: deque(maxlen=HISTORY_STEPS) for j in self.neighbours}
        self._dropped: Counter = Counter()
        self._received: Counter = Counter()
        self._alive: set[int] = set()
        self._lost: set[int] = set()
        self._session = None
        self._publisher = None
        self._entities: list = []
        self._closing = False

    # life cycle -------------------------------------------------------------------------------
    def open(self) -> "EstimateBus":
        """Open the session, subscribe to the neighbours, then declare this agent's token."""
        if self._session is not None:
            raise RuntimeError("bus already open")
        swarm = self.config.swarm_id
        try:
            self._session = zenoh.open(self.config.to_zenoh_config())
        except zenoh.ZError as exc:
            raise RuntimeError(f"Zenoh session of agent {self.label} failed to open "
                               f"(mode {self.config.mode}, listen {list(self.config.listen)}, "
                               f"connect {list(self.config.connect)}): {exc}") from exc
        self._closing = False
        try:
            s = self._session
            for j in sorted(self.neighbours):
                self._entities.append(s.declare_subscriber(
                    publish_key(swarm, j), lambda sample, j=j: self._on_sample(j, sample)))
            self._entities.append(s.liveliness().declare_subscriber(
                f"formation/{swarm}/alive/*", self._on_liveliness, history=True))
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
        entities, self._entities = self._entities, []
        for ent in reversed(entities):
            try:
                ent.undeclare()
            except Exception:  # already gone with the session
                pass
        self._publisher = None
        if self._session is not None:
            session, self._session = self._session, None
            session.close()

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
        self._publisher.put(encode_estimate(msg))

    # receiving (Zenoh threads) ----------------------------------------------------------------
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
            try:
                key_label = label_from_key(self.config.swarm_id, key)
            except ValueError as exc:
                self._drop("foreign_key", str(exc))
                return
            if key_label != label:
                self._drop("foreign_key", f"key {key!r} on the subscriber of {label}")
                return
            if key_label not in self.neighbours:
                self._drop("not_neighbour", f"label {key_label}")
                return
            try:
                msg = decode_estimate(sample.payload.to_bytes(), expected_label=key_label)
            except PayloadError as exc:
                self._drop(exc.reason, f"{key}: {exc}")
                return
            with self._cond:
                held = self._latest.get(key_label)
                if held is not None and msg.step <= held.step:
                    self._dropped["stale"] += 1
                    return
                self._latest[key_label] = msg
                self._history[key_label].append(msg)
                self._received[key_label] += 1
                self._cond.notify_all()
        except Exception:  # never raise into Zenoh
            log.exception("agent %d: error handling a sample", self.label)
            with self._cond:
                self._dropped["callback_error"] += 1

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
        """The newest message held from neighbour ``label`` (None before the first)."""
        self._check_neighbour(label)
        with self._cond:
            return self._latest.get(label)

    def get(self, label: int, step: int) -> EstimateMessage | None:
        """Neighbour ``label``'s message of exactly this step, if still held (the last
        HISTORY_STEPS are). Lockstep needs it: a neighbour may already have published step k
        when this agent computes step k from everyone's step k-1."""
        self._check_neighbour(label)
        with self._cond:
            for msg in reversed(self._history[label]):
                if msg.step == step:
                    return msg
            return None

    def wait_for(self, min_steps: dict[int, int], timeout_s: float) -> bool:
        """Block until each neighbour ``j`` in ``min_steps`` has a message with step >= min_steps[j].

        Returns False after ``timeout_s`` of wall time (a watchdog for dead or hung processes;
        sim-time timeouts belong to the caller) or when the bus is closed meanwhile.
        """
        for j in min_steps:
            self._check_neighbour(j)
        deadline = time.monotonic() + timeout_s

        def ready() -> bool:
            return all((m := self._latest.get(j)) is not None and m.step >= k for j, k in min_steps.items())

        with self._cond:
            while not ready():
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._closing:
                    return False
                self._cond.wait(remaining)
            return True

    def wait_alive(self, labels: Iterable[int], timeout_s: float) -> bool:
        """Block until every label's liveliness token is seen (any agent of the swarm)."""
        wanted = {_check_label(j) for j in labels} - {self.label}
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not wanted <= self._alive:
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self._closing:
                    return False
                self._cond.wait(remaining)
            return True

    @property
    def dropped(self) -> Counter:
        with self._cond:
            return Counter(self._dropped)

    @property
    def received(self) -> Counter:
        with self._cond:
            return Counter(self._received)

    @property
    def alive(self) -> set[int]:
        with self._cond:
            return set(self._alive)

    @property
    def lost(self) -> set[int]:
        with self._cond:
            return set(self._lost)

