"""A run's configuration: what the launcher is asked to do, typed and checked once.

``RunConfig`` is built once, from `formation run`'s command line (bridge/cli/run.py: every flag's
dest is a field) or from bridge/api.py ``start_swarm``'s keywords (``RunConfig.from_options``),
and handed whole to the launcher, which plans each child's own configuration from it
(bridge/swarm/plan.py, bridge/nodes/config.py). ``overrides()`` is the dict of scenario options
run.json records (bridge/scenario/overrides.py ``apply_overrides`` takes it). What needs the
scenario (the labels of ``vehicles``, the profile it resolves to) is checked when the run is
planned; everything else here, with errors that name the field.
"""
from __future__ import annotations

import dataclasses
import typing
from pathlib import Path

from bridge.nodes.config import (DEFAULT_PROFILE, EXCHANGES, LEADER_KINDS, AgentNodeConfig, ConfigError,
                                 check_at_least)
from bridge.scenario.controller_loader import canonical_ref
from bridge.scenario.flags import DISTURBANCE_OPTIONS
from bridge.swarm.fork_server import SPAWN_MODES
from sim.scenario import ScenarioError

DEFAULT_LINK_TIMEOUT_S = AgentNodeConfig.link_timeout_s
# The keyword names start_swarm takes besides the fields' own (bridge/api.py)
ALIASES = {"leader": "leader_kind", "out": "out_dir", "faults": "fault", "partitions": "partition",
           "controller_params": "controller_param", "epoch": "epoch_unix_s"}
UNIT_SUFFIXES = ("_s", "_hz", "_m", "_mps", "_ms", "_deg", "_rad")
NOT_OPTIONS = ("scenario", "lockstep", "control_stdin", "disturbances")  # not start_swarm keywords of their own


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """One `formation run` (its flags in brackets)."""

    scenario: str  # a built-in name or a TOML file
    lockstep: bool = False  # [--lockstep | --realtime]
    duration_s: float | None = None  # [--duration] simulated s (None: the scenario's)
    profile: str = DEFAULT_PROFILE  # [--profile] actuator profile
    leader_kind: str | None = None  # [--leader] virtual | vehicle (None: the scenario's)
    outer_rate_hz: float | None = None  # [--outer-rate]
    exchange: str | None = None  # [--exchange] jacobi | pipelined
    out_dir: str | None = None  # [--out] run directory (None: runs/<scenario>-<time>)
    port_base: int | None = None  # [--port-base] shift every port; 0: free ports
    gcs: str = "default"  # [--gcs] HOST:PORT of the ground station ("default": 127.0.0.1:14550 + port base)
    no_gcs: bool = False  # [--no-gcs]
    zenoh_router: str | None = None  # [--zenoh-router] agents are clients of it (None: a peer mesh)
    net: str | None = None  # [--net] SPEC of the emulated network between agents
    partition: tuple[str, ...] = ()  # [--partition] T1:T2:LABELS
    link_net: str | None = None  # [--link-net] SPEC of the agent-autopilot links
    fault: tuple[str, ...] = ()  # [--fault] 't=T VERB TARGET K'
    controller: str | None = None  # [--controller] MODULE:CLASS or FILE.py:CLASS (a file's path made absolute)
    controller_param: tuple[str, ...] = ()  # [--controller-param] KEY=VALUE
    link_timeout_s: float = DEFAULT_LINK_TIMEOUT_S  # [--link-timeout] wall s before a silent peer is an error
    spawn: str = "fork"  # [--spawn] fork | exec
    stop_on_failure: bool = False  # [--stop-on-failure]
    zenoh_tls_ca: str | None = None  # [--zenoh-tls-ca] (an absolute path)
    zenoh_auth: str | None = None  # [--zenoh-auth] (an absolute path)
    vehicles: str | None = None  # [--vehicles] LABELS of this host, e.g. "0,1" (None: all)
    signing: bool = False  # [--signing]
    key_dir: str | None = None  # [--key-dir]
    epoch_unix_s: float | None = None  # [--epoch] real time: the swarm's t = 0
    clock_offset_s: float = 0.0  # [--clock-offset]
    max_clock_skew_s: float | None = None  # [--max-clock-skew] (None: the agents' default)
    plot: bool = False  # [--plot] write the figures into the run directory
    json: bool = False  # [--json] print one JSON object instead of the tables
    disturbances: dict = dataclasses.field(default_factory=dict)  # [--wind, ...] Scenario.with_overrides keywords
    control_stdin: bool = False  # the agents take UNTIL and QUERY (bridge/api.py; lockstep: held before step 0)

    def __post_init__(self) -> None:
        for name, choices in (("leader_kind", LEADER_KINDS), ("exchange", EXCHANGES), ("spawn", SPAWN_MODES)):
            value = getattr(self, name)
            if value is not None and value not in choices:
                raise ConfigError(name, f"must be one of {', '.join(choices)}, got {value!r}")
        check_at_least("max_clock_skew_s", self.max_clock_skew_s, 0.0)
        check_at_least("link_timeout_s", self.link_timeout_s, 0.0)
        if (self.zenoh_tls_ca or self.zenoh_auth) and not self.zenoh_router:
            raise ConfigError("zenoh_tls_ca, zenoh_auth", "they are settings of the zenoh_router connection")
        for name in ("zenoh_tls_ca", "zenoh_auth"):
            value = getattr(self, name)
            if value:
                if not Path(value).is_file():
                    raise ConfigError(name, f"no such file {value}")
                object.__setattr__(self, name, str(Path(value).resolve()))
        if self.vehicles is not None and not self.zenoh_router:
            raise ConfigError("vehicles", "runs part of the swarm here: the rest must be reached through zenoh_router")
        if self.key_dir and not self.signing:
            raise ConfigError("key_dir", "goes with signing")
        if self.controller:
            try:
                object.__setattr__(self, "controller", canonical_ref(self.controller))
            except ScenarioError as exc:
                raise ConfigError("controller", str(exc)) from None

    def overrides(self) -> dict:
        """The scenario options of this run, as run.json records them (apply_overrides' keys)."""
        out = {"profile": self.profile}
        for key in ("duration_s", "leader_kind", "outer_rate_hz", "exchange", "net", "link_net"):
            if getattr(self, key) is not None:
                out[key] = getattr(self, key)
        for key in ("partition", "fault"):
            if getattr(self, key):
                out[key] = list(getattr(self, key))
        if self.controller:
            out["controller"] = self.controller
        if self.controller_param:
            out["controller_param"] = list(self.controller_param)
        return {**out, **{k: v for k, v in self.disturbances.items() if v is not None}}

    @property
    def gcs_destination(self) -> str | None:
        """Where the autopilots send ground-station traffic (None: nowhere)."""
        return None if self.no_gcs else self.gcs

    @classmethod
    def from_fields(cls, values: dict) -> "RunConfig":
        """From a dict that holds (at least) every field's name, as a parsed command line does."""
        hints = typing.get_type_hints(cls)
        return cls(**{f.name: (tuple(v) if isinstance(v := values[f.name], list) and "tuple" in str(hints[f.name])
                               else v)
                      for f in dataclasses.fields(cls) if f.name in values})

    @classmethod
    def from_options(cls, scenario: str, lockstep: bool, options: dict) -> "RunConfig":
        """From start_swarm's keywords: a field's name or a disturbance keyword (bridge/scenario/flags.py),
        with its unit suffix left on or off, or an alias (ALIASES)."""
        disturbance_types = {key: kind for _, key, kind, _, _ in DISTURBANCE_OPTIONS}
        fields = {f.name: f for f in dataclasses.fields(cls) if f.name not in NOT_OPTIONS}
        hints = typing.get_type_hints(cls)
        values, disturbances = {}, {}
        for key, value in options.items():
            name = option_name(key, set(fields) | set(disturbance_types))
            if value is None:
                continue
            if name in disturbance_types:
                disturbances[name] = coerce(name, value, disturbance_types[name])
            else:
                values[name] = coerce(name, value, hints[name])
        return cls(scenario=str(scenario), lockstep=bool(lockstep), disturbances=disturbances, **values)


def option_name(key: str, names: set[str]) -> str:
    """The field a start_swarm keyword names (ConfigError listing the known names)."""
    for name in (key, ALIASES.get(key, key), *(key + s for s in UNIT_SUFFIXES),
                 *(key[:-len(s)] for s in UNIT_SUFFIXES if key.endswith(s))):
        if name in names:
            return name
    raise ConfigError(key, f"unknown option of formation run; known: {', '.join(sorted(names))}")


def coerce(name: str, value, kind):
    """``value`` as the type ``kind`` (a field's annotation, or a type), as the command line would
    parse its text; ConfigError naming the field."""
    text = str(kind)
    try:
        if kind is bool or text == "bool":
            if not isinstance(value, bool):
                raise ValueError(f"a flag: give True or False, got {value!r}")
            return value
        if "tuple" in text:
            return tuple(str(v) for v in (value if isinstance(value, (list, tuple)) else [value]))
        if kind is float or text.startswith("float"):
            return float(repr(value) if isinstance(value, float) else str(value))
        if kind is int or text.startswith("int"):
            return int(str(value))
        return str(value)
    except ValueError as exc:
        raise ConfigError(name, str(exc)) from None
