"""`formation autopilot`: one simulated PX4-like vehicle of a scenario, as one process.

Reads the scenario (bridge/scenario/reader.py) and MAVLink on two UDP links; publishes MAVLink,
a tlog (`<log-dir>/vehicle<K>.tlog`, readable by mavlogdump.py) and a state log
(`<log-dir>/vehicle<K>.log`: mode changes, failsafes, rejected input) and its truth series
(`<log-dir>/vehicle<K>_truth.csv`: the true state beside the reported one, bridge/runs/series.py).
The disturbance options (--wind, --mass-ratio, --thrust-lag-ms, --pos-noise-m, --seed, ...)
change the plant and its sensors on top of the scenario's sections. Its configuration
(bridge/nodes/config.py AutopilotNodeConfig) comes from its flags, or whole from ``--config
FILE`` (the launcher writes one per child). On start it prints one machine-readable line on
stdout (bridge/nodes/protocol.py Said.READY):

    READY sysid=<K+1> offboard_port=<dest> gcs_port=<dest|off> offboard_local_port=<bound>
          gcs_local_port=<bound|off> local_port=<offboard bound> mode=<realtime|lockstep>

SIGINT/SIGTERM stop it gracefully (tlog flushed and closed, exit code 0).
"""
from __future__ import annotations

import argparse
import dataclasses
import os
import signal
import sys
import time
from pathlib import Path

from bridge.nodes.autopilot import AutopilotNode, open_links
from bridge.cli.disturbance_args import add_disturbance_arguments, disturbance_overrides
from bridge.nodes.heap import freeze_startup_heap
from bridge.mavlink.link import Tlog
from bridge.mavlink.signing import load_signing_key, readable_by_others
from bridge.nodes.config import AutopilotNodeConfig, parse_rates, read_node_document
from bridge.nodes.protocol import ExitCode, Said
from bridge.mavlink.link_emulation import AGENT_LINK_ID, Impairment
from bridge.cli.options import add_fault_arguments, add_network_arguments, network_options
from bridge.swarm.ports import PortPlan
from sim.scenario import ScenarioError
from bridge.scenario.overrides import apply_overrides
from bridge.scenario.reader import load_scenario
from bridge.runs.series import TruthWriter
from sim.autopilot import Autopilot
from sim.mission_leader import build_autopilot


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags; each dest is an AutopilotNodeConfig field, or a scenario override (config_from_args)."""
    p.add_argument("--scenario", required=True, help="scenario file or built-in name (e.g. paper)")
    p.add_argument("--vehicle", type=int, required=True, help="vehicle label K (0 = leader); sysid K+1")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="the whole configuration as one JSON document (bridge/nodes/config.py AutopilotNodeConfig; "
                        "the launcher writes one per child in the run directory): the other options are not read, "
                        "--scenario and --vehicle must be the document's")
    p.add_argument("--port-base", type=int, default=None,
                   help="shift every port by P; 0 = free ports, reported on stdout (default: PX4's ports)")
    p.add_argument("--gcs", default="default",
                   help="GCS destination HOST:PORT, or 'off' (default 127.0.0.1:14550 + port base)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--realtime", dest="lockstep", action="store_false", help="sim time follows the clock (default)")
    mode.add_argument("--lockstep", dest="lockstep", action="store_true",
                      help="advance one outer period per agent setpoint (see bridge/nodes/autopilot.py)")
    p.add_argument("--signing-key", default=None, help="file with the MAVLink 2 signing key (enables signing)")
    p.add_argument("--log-dir", default=None, help="directory for the tlog and the state log (default: none)")
    p.add_argument("--rate", dest="rates", action="append", default=[], metavar="[LINK:]MESSAGE=HZ",
                   help="telemetry rate at start, e.g. ATTITUDE=50 (both links) or gcs:ATTITUDE=5; "
                        "0 disables; repeatable (MAV_CMD_SET_MESSAGE_INTERVAL changes it later)")
    p.add_argument("--duration", dest="stop_after_wall_s", type=float, default=None,
                   help="stop after this many wall seconds")
    p.add_argument("--outer-rate", type=float, default=None, metavar="HZ",
                   help="override time.outer_rate_hz (lockstep: one setpoint advances one outer period)")
    p.add_argument("--offboard-port", type=int, default=None, metavar="PORT",
                   help="where to send offboard telemetry (the agent listens there; default: the port plan's)")
    p.add_argument("--ground-z", dest="ground_z_m", type=float, default=None, metavar="M",
                   help="a ground plane at ENU z = M (m; replaces the scenario's ground_z_m): the vehicle "
                        "rests on it, lands on it and takes off from it (docs/design/processes.md)")
    add_network_arguments(p, link=True)
    add_fault_arguments(p)
    add_disturbance_arguments(p)
    p.set_defaults(lockstep=False)


def config_from_args(args: argparse.Namespace) -> AutopilotNodeConfig:
    """The configuration the flags give (ConfigError naming what is wrong)."""
    overrides = {**network_options(args), **disturbance_overrides(args),
                 **({"outer_rate_hz": args.outer_rate} if args.outer_rate is not None else {})}
    return AutopilotNodeConfig(scenario=args.scenario, vehicle=args.vehicle, lockstep=args.lockstep,
                               overrides=overrides, port_base=args.port_base, gcs=args.gcs,
                               signing_key=args.signing_key, log_dir=args.log_dir, rates=tuple(args.rates),
                               stop_after_wall_s=args.stop_after_wall_s, offboard_port=args.offboard_port,
                               ground_z_m=args.ground_z_m)


def node_config(args: argparse.Namespace) -> AutopilotNodeConfig:
    """--config's document, or the configuration of the flags."""
    if args.config is None:
        return config_from_args(args)
    return read_node_document(AutopilotNodeConfig, args.config, args.scenario, args.vehicle)


def build_core(scenario, label: int, lockstep: bool = False) -> Autopilot:
    """Vehicle ``label``'s autopilot core: the plant's truth, its wind and its sensor noise, from
    the scenario's seed, and a mission leader's mission stored (sim/mission_leader.py: the
    reference simulator builds the same)."""
    return build_autopilot(scenario, label)


def serve(cfg: AutopilotNodeConfig, out=sys.stdout) -> int:
    """Run vehicle ``cfg.vehicle``'s autopilot until stopped. ``cfg.overrides``: outer_rate_hz
    (lockstep: the period a setpoint advances), the network, fault and disturbance options: the
    autopilot applies link_net to what its offboard link receives, in lockstep its own scheduled
    kill, and the disturbances to its plant. ``cfg.offboard_port``: where the agent listens, if
    the launcher picked it (default: the port plan's)."""
    from sim.reference import load_kernels

    label, lockstep, log_dir, signing_key_file = cfg.vehicle, cfg.lockstep, cfg.log_dir, cfg.signing_key
    offboard_rates, gcs_rates = parse_rates(cfg.rates)
    scenario = apply_overrides(load_scenario(cfg.scenario), cfg.overrides)
    if cfg.ground_z_m is not None:
        start_z_m = float(scenario.vehicle(label).initial.p_enu_m[2])
        if cfg.ground_z_m > start_z_m:
            raise ValueError(f"--ground-z {cfg.ground_z_m:g} is above vehicle {label}'s start (z = {start_z_m:g} m)")
        scenario = dataclasses.replace(scenario, ground_z_m=float(cfg.ground_z_m))
    core = build_core(scenario, label, lockstep)
    load_kernels(scenario)  # before the clock starts (sim/reference.py)
    key = load_signing_key(signing_key_file) if signing_key_file else None
    if key is not None and readable_by_others(signing_key_file):
        print(f"formation autopilot: warning: signing key file {signing_key_file} is readable by others; "
              "chmod 600 it", file=sys.stderr)
    plan = PortPlan.for_vehicle(label, cfg.port_base, None if cfg.gcs == "off" else cfg.gcs, cfg.offboard_port)
    tlog = state = truth = None
    if log_dir:
        os.makedirs(log_dir, exist_ok=True)
        tlog = Tlog(os.path.join(log_dir, f"vehicle{label}.tlog"))
        state = open(os.path.join(log_dir, f"vehicle{label}.log"), "w", buffering=1)  # noqa: SIM115
        truth = TruthWriter(Path(log_dir) / f"vehicle{label}_truth.csv")
    links = open_links(plan, label + 1, tlog, key, offboard_rates, gcs_rates)

    def state_log(line: str) -> None:
        if state is not None:
            state.write(line + "\n")

    impairments = {}
    if not scenario.link_network.clean:  # the agent's datagrams, as this end receives them
        impairments["offboard"] = Impairment(scenario.link_network, sender=AGENT_LINK_ID + label, receiver=label)
    kill = [f.step(1.0 / scenario.outer_rate_hz) for f in scenario.faults
            if f.target == "autopilot" and f.label == label and f.verb == "kill"]
    node = AutopilotNode(core, links, scenario.origin, lockstep=lockstep, state_log=state_log,
                         impairments=impairments, exit_at_step=min(kill) if lockstep and kill else None,
                         truth_log=truth)
    stop = {"flag": False}

    def on_signal(_sig, _frame):
        stop["flag"] = True

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    off, gcs_link = links[0], (links[1] if len(links) > 1 else None)
    freeze_startup_heap()
    print(f"{Said.READY.value} sysid={label + 1} offboard_port={plan.offboard_remote} "
          f"gcs_port={plan.gcs_remote if gcs_link else 'off'} offboard_local_port={off.local_port} "
          f"gcs_local_port={gcs_link.local_port if gcs_link else 'off'} local_port={off.local_port} "
          f"mode={'lockstep' if lockstep else 'realtime'} signing={'on' if key else 'off'}",
          file=out, flush=True)
    t_end = None if cfg.stop_after_wall_s is None else time.monotonic() + cfg.stop_after_wall_s
    try:
        if node.run(lambda: stop["flag"] or (t_end is not None and time.monotonic() >= t_end)) == "killed":
            if state is not None:
                state.flush()
            os._exit(ExitCode.KILLED)  # as SIGKILL would: no clean-up (docs/design/faults-network.md, lockstep)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        for link in links:
            link.sock.close()
        if tlog is not None:
            tlog.flush()
            tlog.close()
        if state is not None:
            state.close()
        if truth is not None:
            truth.close()
    return 0


def run(args) -> int:
    try:
        return serve(node_config(args))
    except (ScenarioError, OSError, ValueError) as exc:  # ConfigError is a ValueError
        print(f"formation autopilot: {exc}", file=sys.stderr)
        return ExitCode.USAGE


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="formation autopilot", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
