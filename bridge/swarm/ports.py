"""The port plan of the swarm (docs/design/frames-ids-ports.md): the one place that knows the port
arithmetic, and the one free-port helper.

PX4's multi-vehicle SITL numbering, kept exactly for vehicle labels k = 0..9 (MAVLink system
id k + 1; PX4's px4-rc.mavlink):
- 14540 + k: the offboard API port. The autopilot sends there; the agent (or MAVSDK,
  ``udpin://0.0.0.0:14540``) listens there.
- 14580 + k: the autopilot's own end of that link (where the agent's packets go).
- 18570 + k: the autopilot's end of its ground-station link.
- 14550: the ground-station port every autopilot sends to (QGroundControl, MAVProxy).
PX4's numbering breaks at 10: 14540 + 10 is 14550, and PX4 itself sends every instance from
10 up to 14549, one port for all of them. Ours, for labels 10..999, one block of 1000 ports
per role, away from PX4's ports and below Linux's ephemeral range (32768 and up):
- 24000 + k: the offboard API port (where agent k listens);
- 25000 + k: the autopilot's end of the offboard link;
- 26000 + k: the autopilot's end of its ground-station link.
So no two ports of a plan are equal for any swarm of up to 1000 vehicles
(``check_port_plan``, run by the launcher before anything starts; tests/unit/test_port_plan.py
checks every size up to 250). A port base b shifts every port by b (the plan must then stay
below 65536); base 0 means free ports, picked now (``free_udp_ports``: distinct, held
together while picked, from 27000 up, outside the ephemeral range, none that a process of this
host picked in the last 5 minutes).
"""
from __future__ import annotations

import fcntl
import os
import random
import socket
import tempfile
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

OFFBOARD_API_PORT = 14540  # + k: where the agent of vehicle k listens (k <= 9)
AUTOPILOT_OFFBOARD_PORT = 14580  # + k: the autopilot's end of the offboard link (k <= 9)
AUTOPILOT_GCS_PORT = 18570  # + k: the autopilot's end of the ground-station link (k <= 9)
GCS_PORT = 14550  # every autopilot sends ground-station traffic here
PX4_LABELS = 10  # labels 0..9 keep PX4's ports
OFFBOARD_API_PORT_HIGH = 24000  # + k, k >= 10
AUTOPILOT_OFFBOARD_PORT_HIGH = 25000  # + k, k >= 10
AUTOPILOT_GCS_PORT_HIGH = 26000  # + k, k >= 10
MAX_LABEL = 999  # one block of 1000 per role
HOST = "127.0.0.1"


class PortPlanError(ValueError):
    """The port plan cannot serve a swarm: a label outside it, two uses of one port, or a port
    past 65535; the message names them."""


def _base(label: int, low: int, high: int) -> int:
    if not 0 <= label <= MAX_LABEL:
        raise PortPlanError(f"vehicle label {label} is outside the port plan (labels 0..{MAX_LABEL})")
    return low + label if label < PX4_LABELS else high + label


def offboard_api_port(label: int, port_base: int | None = None) -> int:
    """Where vehicle ``label``'s autopilot sends offboard telemetry and its agent listens."""
    return _base(label, OFFBOARD_API_PORT, OFFBOARD_API_PORT_HIGH) + (port_base or 0)


def autopilot_offboard_port(label: int, port_base: int | None = None) -> int:
    """The autopilot's end of vehicle ``label``'s offboard link."""
    return _base(label, AUTOPILOT_OFFBOARD_PORT, AUTOPILOT_OFFBOARD_PORT_HIGH) + (port_base or 0)


def autopilot_gcs_port(label: int, port_base: int | None = None) -> int:
    """The autopilot's end of vehicle ``label``'s ground-station link."""
    return _base(label, AUTOPILOT_GCS_PORT, AUTOPILOT_GCS_PORT_HIGH) + (port_base or 0)


def gcs_port(port_base: int | None = None) -> int:
    return GCS_PORT + (port_base or 0)


def vehicle_ports(label: int, port_base: int | None = None) -> dict[str, int]:
    """The fixed UDP ports of vehicle ``label`` by what they are."""
    return {"offboard API": offboard_api_port(label, port_base),
            "autopilot offboard end": autopilot_offboard_port(label, port_base),
            "autopilot GCS end": autopilot_gcs_port(label, port_base)}


def check_port_plan(labels, port_base: int | None = None, gcs: int | str | None = "default") -> dict[int, str]:
    """Every fixed UDP port a swarm of ``labels`` uses, by what it is for. gcs: the
    ground-station port its autopilots send to on this host ("default": the plan's, shifted by
    the base; None: none). Raises PortPlanError naming a label outside the plan, the two uses
    of a port that collide, or a port past 65535. Base 0 (free ports) has no fixed ports: only
    the labels are checked."""
    used: dict[int, str] = {}
    if gcs is not None and port_base != 0:
        used[gcs_port(port_base) if gcs == "default" else int(gcs)] = "the ground-station port"
    for k in labels:
        ports = vehicle_ports(k, port_base or None)  # checks the label
        if port_base == 0:
            continue
        for what, port in ports.items():
            if not 0 < port <= 65535:
                raise PortPlanError(f"vehicle {k}'s {what} would be udp port {port}, past 65535 "
                                    f"(port base {port_base}); use a smaller --port-base, or 0 for free ports")
            if port in used:
                raise PortPlanError(f"udp port {port} is both {used[port]} and vehicle {k}'s {what}")
            used[port] = f"vehicle {k}'s {what}"
    return used


@dataclass(frozen=True)
class PortPlan:
    """Local ports and default destinations of one autopilot's two links."""

    offboard_local: int
    offboard_remote: int
    gcs_local: int
    gcs_remote: int | None
    gcs_host: str = HOST

    @classmethod
    def for_vehicle(cls, label: int, port_base: int | None, gcs: str | None = "default",
                    offboard_remote: int | None = None) -> "PortPlan":
        """port_base None: the plan's ports (PX4's for labels 0..9); > 0: all shifted by it; 0:
        free ports (picked now). gcs: "default" (the plan's GCS port), None (no GCS link) or
        "HOST:PORT". offboard_remote: where the agent listens, if the caller picked it (the
        launcher picks every vehicle's free port at once, so that no two are the same)."""
        if port_base == 0:  # locals: bound to port 0 by the links; remotes: free right now
            _base(label, 0, 0)  # the label must be in the plan
            ob_l, g_l = 0, 0
            ob_r, g_r = free_udp_port(), free_udp_port()
        else:
            b = port_base or 0
            ob_l, ob_r = autopilot_offboard_port(label, b), offboard_api_port(label, b)
            g_l, g_r = autopilot_gcs_port(label, b), gcs_port(b)
        if offboard_remote is not None:
            ob_r = offboard_remote
        host = HOST
        if gcs is None:
            g_r = None
        elif gcs != "default":
            host, _, port = gcs.rpartition(":")
            g_r = int(port)
            host = host or HOST
        return cls(ob_l, ob_r, g_l, g_r, host)

    def bound_ports(self) -> dict[int, str]:
        """The fixed ports this plan binds or listens on (none for free ports), by what they are."""
        if self.offboard_local == 0:
            return {}
        return {self.offboard_remote: "offboard API", self.offboard_local: "autopilot", self.gcs_local: "autopilot GCS link"}


FREE_PORT_LOW = 27000  # free ports are picked from here up, outside the ephemeral range (above the plan's blocks)
_PICKER = random.Random()  # its own generator: a test that seeds the global one must not pick our ports


def _ephemeral_range() -> tuple[int, int]:
    """The ports the kernel hands out to unbound sockets (connects, sendto), first and last."""
    try:
        low, high = map(int, open("/proc/sys/net/ipv4/ip_local_port_range").read().split()[:2])
        return low, high
    except (OSError, ValueError):
        return 32768, 60999


PICK_HOLD_S = 300.0  # a free port picked on this host is not picked again for this long


def _ledger_path() -> Path:
    """This host's (and user's) ledger of the free ports picked lately (``_picked_lately``)."""
    return Path(tempfile.gettempdir()) / f"formation-sitl-picked-ports-{os.getuid()}"


def _unexpired(lines: list[str], now_s: float, hold_s: float = PICK_HOLD_S) -> dict[tuple[str, int], float]:
    """The ledger's entries ("kind port unix_time" lines) picked less than hold_s ago; a line
    that is not one is dropped."""
    out = {}
    for line in lines:
        try:
            kind, port, t = line.split()
            if now_s - float(t) < hold_s:
                out[(kind, int(port))] = float(t)
        except ValueError:
            continue
    return out


@contextmanager
def _picked_lately():
    """The free ports every process of this host picked in the last PICK_HOLD_S (a dict of
    (kind, port) -> time, to add this pick to), under an exclusive lock of the ledger.

    A picked port is released at once and bound later by the child it is for: until then only
    this ledger keeps another launcher started at the same moment from picking it too (seen:
    two runs started at once took one Zenoh port, "Address already in use"). Without a ledger
    (an unwritable temporary directory) the pick is still random and checked free."""
    try:
        f = open(_ledger_path(), "a+")  # noqa: SIM115 - closed below, after the lock
    except OSError:
        yield {}
        return
    with f:
        fcntl.flock(f, fcntl.LOCK_EX)  # released when f closes
        f.seek(0)
        now = time.time()
        picked = _unexpired(f.read().splitlines(), now)
        yield picked
        f.seek(0)
        f.truncate()  # what expired goes
        f.write("".join(f"{kind} {port} {t:.3f}\n" for (kind, port), t in picked.items()))


def _free_ports(n: int, kind: int, host: str) -> list[int]:
    """n distinct ports of one socket kind that were free on ``host`` a moment ago, held bound
    together while picked (so that no two are the same), and none picked on this host in the
    last PICK_HOLD_S (``_picked_lately``).

    Picked at random outside the kernel's ephemeral range (from FREE_PORT_LOW up to it, and
    above it), not with bind(0): a port from the ephemeral range can be taken, between now and
    the moment its process binds it, as the local port of any outgoing connection of this host
    (a Zenoh mesh makes one per pair of agents): seen as "Address already in use" from a
    swarm's agent. Falls back to bind(0) if the range is exhausted."""
    low, high = _ephemeral_range()
    name = "udp" if kind == socket.SOCK_DGRAM else "tcp"
    with _picked_lately() as picked:
        candidates = [p for p in (*range(FREE_PORT_LOW, low), *range(high + 1, 65536)) if (name, p) not in picked]
        if len(candidates) < 4 * n:
            candidates = []
        _PICKER.shuffle(candidates)
        socks = []
        try:
            for port in candidates:
                if len(socks) == n:
                    break
                s = socket.socket(socket.AF_INET, kind)
                try:
                    s.bind((host, port))
                except OSError:
                    s.close()
                    continue
                socks.append(s)
            while len(socks) < n:
                s = socket.socket(socket.AF_INET, kind)
                s.bind((host, 0))
                socks.append(s)
            ports = [s.getsockname()[1] for s in socks]
        finally:
            for s in socks:
                s.close()
        now = time.time()
        picked.update({(name, p): now for p in ports})
    return ports


def free_udp_ports(n: int, host: str = HOST) -> list[int]:
    """n distinct UDP ports that were free on ``host`` a moment ago."""
    return _free_ports(n, socket.SOCK_DGRAM, host)


def free_udp_port(host: str = HOST) -> int:
    """A UDP port that was free on ``host`` a moment ago."""
    return _free_ports(1, socket.SOCK_DGRAM, host)[0]


def free_tcp_ports(n: int, host: str = HOST) -> list[int]:
    """n distinct TCP ports that were free on ``host`` a moment ago."""
    return _free_ports(n, socket.SOCK_STREAM, host)


class PortInUse(OSError):
    """A port of the plan is taken; the message names it and what it is for."""


def check_udp_ports_free(ports: dict[int, str], host: str = HOST) -> None:
    """Raise PortInUse naming the first of ``ports`` (port -> what it is for) that is taken."""
    for port, what in ports.items():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind((host, port))
            except OSError:
                raise PortInUse(f"udp port {port} ({what}) is already in use; stop what holds it, or pass "
                                "--port-base 0 for free ports") from None
