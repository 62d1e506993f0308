"""The Zenoh session settings of the estimate bus (docs/design/zenoh.md): ``BusConfig``, one
session, and ``peer_mesh_configs``, the full mesh of peer sessions on one host.

``BusConfig`` describes one Zenoh session: peer mode (default) on explicit endpoints with
multicast and gossip scouting off, so two runs on one machine never see each other, or client
mode through a Zenoh router (``connect`` = the router's endpoint), which is how a swarm spans
machines. In peer mode Zenoh peers do not forward for each other: every pair of agents that
exchange messages must be connected directly. ``peer_mesh_configs`` builds that full mesh on
loopback: each of the n sessions listens on its own port and connects to all the others
(whichever starts second completes the link; failed connects are retried in the background).
Which ports is the caller's (the swarm's port plan picks free ones: bridge/swarm/ports.py).
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from typing import Iterable

import zenoh

from bridge.bus.wire import check_swarm

_MODES = ("peer", "client")
CONNECT_RETRY_FACTOR = 2  # each failed connect waits this many times longer, up to connect_retry_max_ms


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
            "period_increase_factor": CONNECT_RETRY_FACTOR,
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


def peer_mesh_configs(n: int, swarm_id: str, host: str = "127.0.0.1", *,
                      ports: Iterable[int], **options) -> list[BusConfig]:
    """Configs of n peer sessions that form a full mesh on ``host``.

    Session i listens on ``tcp/<host>:<ports[i]>`` and connects to every other session's port,
    so any start order works: a connect to a session not up yet is retried in the background.
    ``ports``: n distinct TCP ports, e.g. ``bridge.swarm.ports.free_tcp_ports(n)`` (another
    program could take one before Zenoh binds it, in which case ``EstimateBus.open`` fails
    naming the endpoint). ``options`` go to every BusConfig (e.g. ``lease_ms``). The swarm
    launcher gives config k to the agent of label k.
    """
    if n < 1:
        raise ValueError(f"a mesh needs at least one session, got n={n}")
    ports = list(ports)
    if len(ports) != n or len(set(ports)) != n:
        raise ValueError(f"need {n} distinct ports, got {ports}")
    eps = [f"tcp/{host}:{p}" for p in ports]
    return [BusConfig(swarm_id=swarm_id, mode="peer", listen=(eps[i],),
                      connect=tuple(e for j, e in enumerate(eps) if j != i), **options)
            for i in range(n)]
