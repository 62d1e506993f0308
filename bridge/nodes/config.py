"""What one node process is handed: the whole configuration of an agent or an autopilot, typed,
checked once, and written as one JSON document.

The launcher (bridge/swarm/launcher.py) writes each child's document into the run directory and
starts the child with a short command line (``python -m bridge.cli agent --scenario S --vehicle K
--config FILE``: the title ``pgrep -f`` finds); the child reads the document back. Standalone,
``formation agent`` and ``formation autopilot`` build the same dataclass from their flags
(bridge/cli/agent.py, bridge/cli/autopilot.py). ``overrides`` holds the scenario options with
the keys run.json records (bridge/scenario/overrides.py ``apply_overrides``). Errors name the field.
"""
from __future__ import annotations

import dataclasses
import json
import math
import typing
from pathlib import Path

from bridge.mavlink.link import TELEMETRY_IDS
from bridge.mavlink.telemetry import GCS_RATES_HZ, OFFBOARD_RATES_HZ

LEADER_KINDS = ("virtual", "vehicle")  # the leader: the trajectory alone, or flown on a vehicle
EXCHANGES = ("jacobi", "pipelined")  # how followers exchange the observer's rates
DEFAULT_PROFILE = "realistic"  # MAVLink's normalized thrust cannot carry the ideal actuator profile
MAX_PORT_BASE = 50000  # the highest --port-base: PX4's ports (14540..14560 + 2 per vehicle) stay below 65536
MAX_RATE_HZ = 1000.0  # the highest telemetry rate an autopilot streams a message at


class ConfigError(ValueError):
    """A configuration that cannot run; the message names the field."""

    def __init__(self, name: str, message: str) -> None:
        super().__init__(f"{name}: {message}")
        self.field = name


def check_host_port(name: str, text: str) -> tuple[str, int]:
    """``HOST:PORT`` -> (host, port); ConfigError naming ``name`` if it is not one."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(name, f"must be HOST:PORT, got {text!r}")
    return host, int(port)


def check_at_least(name: str, value, low: float) -> None:
    if value is not None and not value >= low:
        raise ConfigError(name, f"must be >= {low:g}, got {value!r}")


def to_document(config) -> dict:
    """A config dataclass as a JSON-able dict (tuples as lists)."""
    return {f.name: (list(v) if isinstance(v := getattr(config, f.name), tuple) else v)
            for f in dataclasses.fields(config)}


def from_document(cls, data: dict):
    """``cls`` from the dict ``to_document`` made (lists back to tuples); unknown keys are refused."""
    if not isinstance(data, dict):
        raise ConfigError(cls.__name__, f"a configuration is a JSON object, got {type(data).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(", ".join(unknown), f"not a field of {cls.__name__}")
    hints = typing.get_type_hints(cls)
    values = {k: (tuple(v) if isinstance(v, list) and "tuple" in str(hints[k]) else v) for k, v in data.items()}
    try:
        return cls(**values)
    except TypeError as exc:  # a required field is missing
        raise ConfigError(cls.__name__, str(exc)) from None


def write_document(config, path: Path) -> Path:
    path.write_text(json.dumps(to_document(config), indent=1) + "\n")
    return path


def read_document(cls, path: str | Path):
    """The config of class ``cls`` in the JSON file ``path``."""
    try:
        data = json.loads(Path(path).read_text())
    except OSError as exc:
        raise ConfigError("--config", f"cannot read {path}: {exc.strerror}") from None
    except ValueError as exc:
        raise ConfigError("--config", f"{path} is not JSON: {exc}") from None
    return from_document(cls, data)


def read_node_document(cls, path: str | Path, scenario: str, vehicle: int):
    """The node config of class ``cls`` in ``path``, which must be of that scenario and vehicle
    (the command line's --scenario and --vehicle, what ``ps`` shows of the process)."""
    cfg = read_document(cls, path)
    if (cfg.scenario, cfg.vehicle) != (scenario, vehicle):
        raise ConfigError("--config", f"{path} is scenario {cfg.scenario!r} vehicle {cfg.vehicle}, "
                                      f"not --scenario {scenario!r} --vehicle {vehicle}")
    return cfg


@dataclasses.dataclass(frozen=True)
class AgentNodeConfig:
    """One agent process (bridge/nodes/agent.py), as `formation agent` takes it."""

    scenario: str  # a built-in name or a TOML file
    vehicle: int  # label K (0: the leader)
    lockstep: bool = False
    overrides: dict = dataclasses.field(default_factory=dict)  # scenario options, run.json's keys
    mavlink_port: int | None = None  # offboard UDP port to listen on (None: 14540 + K)
    autopilot: str | None = None  # HOST:PORT of the autopilot's end (None: the first heartbeat's sender)
    signing_key: str | None = None  # MAVLink 2 signing key file
    out_dir: str | None = None  # where agent<K>.csv and the other logs go
    swarm_id: str | None = None  # Zenoh swarm id (None: the scenario's)
    zenoh_listen: tuple[str, ...] = ()
    zenoh_connect: tuple[str, ...] = ()
    zenoh_router: str | None = None  # connect through this router (client mode)
    zenoh_tls_ca: str | None = None  # CA file of the router's certificate
    zenoh_auth: str | None = None  # user:password file; the agent logs in as agent<K>
    clock_offset_s: float = 0.0  # real time: added to this host's wall clock
    max_clock_skew_s: float = 0.01  # real time through a router: refuse to engage past it (0: no check)
    start_timeout_s: float = 60.0  # wall s to wait for the neighbours' first messages
    go_stdin: bool = False  # wait for "GO <epoch>" on stdin after READY
    control_stdin: bool = False  # after GO, read UNTIL and QUERY on stdin (bridge/nodes/protocol.py)
    until_step: int | None = None  # with control_stdin, lockstep: start held before this step
    epoch_unix_s: float | None = None  # real time: the swarm's t = 0
    link_timeout_s: float = 10.0  # wall s before a silent peer is an error
    autopilot_timeout_s: float = 30.0  # wall s of retrying an autopilot that does not answer
    join_step: int | None = 0  # a replacement joins at this step (None: never, only keeps the clock)

    def __post_init__(self) -> None:
        if not isinstance(self.vehicle, int) or isinstance(self.vehicle, bool) or self.vehicle < 0:
            raise ConfigError("vehicle", f"must be a label >= 0, got {self.vehicle!r}")
        if self.autopilot is not None:
            check_host_port("autopilot", self.autopilot)
        if self.join_step is not None and (not isinstance(self.join_step, int) or self.join_step < 0):
            raise ConfigError("join_step", f"must be a step >= 0 or never, got {self.join_step!r}")
        for name in ("link_timeout_s", "autopilot_timeout_s", "start_timeout_s", "max_clock_skew_s"):
            check_at_least(name, getattr(self, name), 0.0)
        if not isinstance(self.overrides, dict):
            raise ConfigError("overrides", f"must be a dict of scenario options, got {self.overrides!r}")


@dataclasses.dataclass(frozen=True)
class AutopilotNodeConfig:
    """One autopilot process (bridge/nodes/autopilot.py), as `formation autopilot` takes it."""

    scenario: str
    vehicle: int  # label K; its MAVLink system id is K + 1
    lockstep: bool = False
    overrides: dict = dataclasses.field(default_factory=dict)  # network, fault, outer rate, disturbances
    port_base: int | None = None  # shift every port (0: free ports, reported on stdout; None: PX4's)
    gcs: str = "default"  # HOST:PORT, "off", or "default" (127.0.0.1:14550 + port base)
    signing_key: str | None = None
    log_dir: str | None = None  # tlog, state log and truth series (None: none)
    rates: tuple[str, ...] = ()  # [LINK:]MESSAGE=HZ telemetry rates at start
    stop_after_wall_s: float | None = None  # stop after this many wall seconds (None: when stopped)
    offboard_port: int | None = None  # where the agent listens (None: the port plan's)
    ground_z_m: float | None = None  # a ground plane (ENU z, m) replacing the scenario's (None: the scenario's)

    def __post_init__(self) -> None:
        if self.ground_z_m is not None and not (isinstance(self.ground_z_m, (int, float))
                                                and not isinstance(self.ground_z_m, bool)
                                                and math.isfinite(self.ground_z_m)):
            raise ConfigError("ground_z_m", f"must be a finite height (m), got {self.ground_z_m!r}")
        if not isinstance(self.vehicle, int) or isinstance(self.vehicle, bool) or self.vehicle < 0:
            raise ConfigError("vehicle", f"must be a label >= 0, got {self.vehicle!r}")
        if self.gcs not in ("default", "off"):
            host, sep, port = self.gcs.rpartition(":")
            if not sep or not port.isdigit() or not 0 < int(port) < 65536:
                raise ConfigError("gcs", f"must be HOST:PORT or off, got {self.gcs!r}")
        if self.port_base is not None and not 0 <= self.port_base <= MAX_PORT_BASE:
            raise ConfigError("port_base", f"must be in 0..{MAX_PORT_BASE}, got {self.port_base}")
        parse_rates(self.rates)
        if not isinstance(self.overrides, dict):
            raise ConfigError("overrides", f"must be a dict of scenario options, got {self.overrides!r}")


def parse_rates(specs) -> tuple[dict[str, float], dict[str, float]]:
    """`[LINK:]MESSAGE=HZ` items -> (offboard rates, gcs rates), starting from the defaults."""
    rates = {"offboard": dict(OFFBOARD_RATES_HZ), "gcs": dict(GCS_RATES_HZ)}
    for spec in specs:
        lhs, sep, hz = spec.partition("=")
        link, _, name = lhs.rpartition(":")
        links = [link] if link else ["offboard", "gcs"]
        try:
            value = float(hz)
        except ValueError:
            value = math.nan
        if not sep or name not in TELEMETRY_IDS or any(l not in rates for l in links) \
                or not (math.isfinite(value) and 0.0 <= value <= MAX_RATE_HZ):
            raise ValueError(f"bad --rate {spec!r}: want [offboard:|gcs:]MESSAGE=HZ (0..{MAX_RATE_HZ:g}), MESSAGE one "
                             f"of {', '.join(TELEMETRY_IDS)}")
        for l in links:
            rates[l][name] = value
    return rates["offboard"], rates["gcs"]
