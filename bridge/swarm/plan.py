"""The launch plan: from a run's configuration to what each child process is given, as pure
functions (no process, socket or file: the ports picked free come in as arguments).

A child is a ``ChildSpec``: its name (``autopilot1``, ``agent0``), its role, its label, and its
whole configuration (bridge/nodes/config.py), which the launcher writes into the run directory
and names on the child's short command line (``ChildSpec.argv``). Autopilots are planned first;
the agents' plan takes what the autopilots reported on their READY lines (the ports they bound).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

from bridge.bus.config import peer_mesh_configs
from bridge.nodes.config import AgentNodeConfig, AutopilotNodeConfig
from bridge.swarm.config import RunConfig
from sim.scenario import Scenario

# The scenario options an autopilot applies besides the disturbances: the network and faults (its
# offboard link's impairment, its own lockstep kill), the outer period a lockstep setpoint advances,
# and the leader's kind (a leader's vehicle on a mission stores it: sim/mission_leader.py).
AUTOPILOT_OVERRIDES = ("net", "link_net", "partition", "fault", "outer_rate_hz", "leader_kind")
LOCALHOST = "127.0.0.1"
ROLES = ("autopilot", "agent")


@dataclasses.dataclass(frozen=True)
class ChildSpec:
    """One child process of the plan."""

    role: str  # "autopilot" | "agent"
    label: int
    config: AgentNodeConfig | AutopilotNodeConfig

    @property
    def name(self) -> str:
        """``agent2``: the vehicle's process of this role (a restart is a new process of the same name)."""
        return f"{self.role}{self.label}"

    def argv(self, config_path: Path) -> list[str]:
        """The command line after ``python -m bridge.cli``: short, the rest is in the document."""
        return [self.role, "--scenario", self.config.scenario, "--vehicle", str(self.label),
                "--config", str(config_path)]

    def joining_at(self, join_step: int | None) -> "ChildSpec":
        """A replacement agent that joins at ``join_step`` (None: never, it only keeps the clock)."""
        return dataclasses.replace(self, config=dataclasses.replace(self.config, join_step=join_step))


def scenario_ref(scenario: str) -> str:
    """What the children load: a file's absolute path, or the built-in's name."""
    return str(Path(scenario).resolve()) if Path(scenario).exists() else scenario


def host_labels(scenario: Scenario, vehicles: list[int] | None) -> list[int]:
    """The labels whose agents run on this host (None: every label)."""
    return list(scenario.labels) if vehicles is None else sorted(vehicles)


def vehicle_labels(scenario: Scenario, labels: list[int]) -> list[int]:
    """The labels among ``labels`` that fly a vehicle (an autopilot): not a virtual leader."""
    return [k for k in labels if not (k == 0 and scenario.leader_kind == "virtual")]


def gcs_argument(config: RunConfig, gcs_port: int) -> str:
    """The autopilots' --gcs: off, the run's HOST:PORT, or the default port on this host."""
    if config.gcs_destination is None:
        return "off"
    return config.gcs if config.gcs != "default" else f"{LOCALHOST}:{gcs_port}"


def run_meta(config: RunConfig, scenario: Scenario, labels: list[int], gcs: str, signing: list[int],
             started_unix_s: float) -> dict:
    """run.json as the launcher first writes it (the supervisor adds PIDs and ports as they come)."""
    return {"scenario": scenario_ref(config.scenario), "overrides": config.overrides(),
            "mode": "lockstep" if config.lockstep else "realtime", "labels": labels, "gcs": gcs,
            "started_unix_s": started_unix_s, "swarm_labels": list(scenario.labels), "signing": sorted(signing),
            "faults": [str(f) for f in scenario.faults]}


def plan_autopilots(config: RunConfig, vehicles: list[int], *, out_dir: Path, gcs: str,
                    signing_keys: dict[int, str], offboard_ports: dict[int, int]) -> list[ChildSpec]:
    """One autopilot per vehicle; ``offboard_ports``: where each one's agent listens, when the
    ports are picked free (port base 0), else empty (the port plan's)."""
    overrides = {k: v for k, v in config.overrides().items() if k in AUTOPILOT_OVERRIDES or k in config.disturbances}
    return [ChildSpec("autopilot", k, AutopilotNodeConfig(
        scenario=scenario_ref(config.scenario), vehicle=k, lockstep=config.lockstep, overrides=overrides,
        port_base=config.port_base, gcs=gcs,
        signing_key=signing_keys.get(k), log_dir=str(out_dir), offboard_port=offboard_ports.get(k)))
        for k in vehicles]


def plan_agents(config: RunConfig, scenario: Scenario, labels: list[int], *, out_dir: Path,
                signing_keys: dict[int, str], autopilot_ports: dict[int, tuple[int, int]],
                mesh_ports: list[int] | None) -> list[ChildSpec]:
    """One agent per label; ``autopilot_ports``: label -> (the port its agent listens on, the port
    its autopilot bound), from the autopilots' READY lines; ``mesh_ports``: the Zenoh peer mesh's
    listening ports, one per label (None: the agents are clients of config.zenoh_router)."""
    mesh = None if mesh_ports is None else peer_mesh_configs(len(labels), scenario.swarm_id, ports=mesh_ports)
    control = {"control_stdin": True, "until_step": 0 if config.lockstep else None} if config.control_stdin else {}
    skew = {} if config.max_clock_skew_s is None else {"max_clock_skew_s": config.max_clock_skew_s}
    specs = []
    for i, k in enumerate(labels):
        link = {}
        if k in autopilot_ports:
            listen_port, autopilot_port = autopilot_ports[k]
            link = {"mavlink_port": listen_port, "autopilot": f"{LOCALHOST}:{autopilot_port}"}
        bus = {"zenoh_router": config.zenoh_router} if mesh is None else \
            {"zenoh_listen": tuple(mesh[i].listen), "zenoh_connect": tuple(mesh[i].connect)}
        specs.append(ChildSpec("agent", k, AgentNodeConfig(
            scenario=scenario_ref(config.scenario), vehicle=k, lockstep=config.lockstep,
            overrides=config.overrides(), out_dir=str(out_dir), go_stdin=True, link_timeout_s=config.link_timeout_s,
            signing_key=signing_keys.get(k), zenoh_tls_ca=config.zenoh_tls_ca, zenoh_auth=config.zenoh_auth,
            clock_offset_s=config.clock_offset_s, **skew, **control, **link, **bus)))
    return specs
