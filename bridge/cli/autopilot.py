"""`formation autopilot`: one simulated PX4-like vehicle of a scenario, as one process.

Reads the scenario (bridge/scenario/reader.py) and MAVLink on two UDP links; publishes MAVLink,
a tlog (`<log-dir>/vehicle<K>.tlog`, readable by mavlogdump.py) and a state log
(`<log-dir>/vehicle<K>.log`: mode changes, failsafes, rejected input) and its truth series
(`<log-dir>/vehicle<K>_truth.csv`: the true state beside the reported one, bridge/runs/series.py).
The disturbance options (--wind, --mass-ratio, --thrust-lag-ms, --pos-noise-m, --seed, ...)
change the plant and its sensors on top of the scenario's sections. On start it prints
one machine-readable line on stdout:

    READY sysid=<K+1> offboard_port=<dest> gcs_port=<dest|off> offboard_local_port=<bound>
          gcs_local_port=<bound|off> local_port=<offboard bound> mode=<realtime|lockstep>

SIGINT/SIGTERM stop it gracefully (tlog flushed and closed, exit code 0).
"""
from __future__ import annotations

import argparse
import math
import os
import signal
import sys
import time
from pathlib import Path

from bridge.nodes.autopilot import AutopilotNode, open_links
from bridge.cli.disturbance_args import add_disturbance_arguments, disturbance_overrides
from bridge.nodes.heap import freeze_startup_heap
from bridge.mavlink.link import TELEMETRY_IDS, Tlog
from bridge.mavlink.signing import load_signing_key, readable_by_others
from bridge.mavlink.telemetry import GCS_RATES_HZ, OFFBOARD_RATES_HZ
from bridge.mavlink.link_emulation import AGENT_LINK_ID, Impairment
from bridge.cli.options import add_fault_arguments, add_network_arguments, network_options
from bridge.swarm.ports import PortPlan
from bridge.scenario.reader import ScenarioError, apply_overrides, load_scenario
from bridge.runs.series import TruthWriter
from sim.autopilot import Autopilot, AutopilotConfig


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, help="scenario file or built-in name (e.g. paper)")
    p.add_argument("--vehicle", type=int, required=True, help="vehicle label K (0 = leader); sysid K+1")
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
    p.add_argument("--rate", action="append", default=[], metavar="[LINK:]MESSAGE=HZ",
                   help="telemetry rate at start, e.g. ATTITUDE=50 (both links) or gcs:ATTITUDE=5; "
                        "0 disables; repeatable (MAV_CMD_SET_MESSAGE_INTERVAL changes it later)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many wall seconds")
    p.add_argument("--outer-rate", type=float, default=None, metavar="HZ",
                   help="override time.outer_rate_hz (lockstep: one setpoint advances one outer period)")
    p.add_argument("--offboard-port", type=int, default=None, metavar="PORT",
                   help="where to send offboard telemetry (the agent listens there; default: the port plan's)")
    add_network_arguments(p, link=True)
    add_fault_arguments(p)
    add_disturbance_arguments(p)
    p.set_defaults(lockstep=False)


def build_core(scenario, label: int, lockstep: bool = False) -> Autopilot:
    """Vehicle ``label``'s autopilot core: the plant's truth, its wind and its sensor noise, from
    the scenario's seed (the reference simulator builds the same, sim/plant.py)."""
    spec = scenario.vehicle(label)
    cfg = AutopilotConfig(params=spec.params, initial=spec.initial, gains=scenario.attitude,
                          diff=scenario.differentiator, inner_rate_hz=scenario.inner_rate_hz,
                          outer_rate_hz=scenario.outer_rate_hz,
                          thrust_full_scale_n=scenario.mavlink_thrust_full_scale_n(label),
                          sys_id=label + 1, ground_z_enu_m=scenario.ground_z_m, model=spec.nominal,
                          min_stream_s=0.0 if lockstep else 1.0, plant=spec.plant,
                          wind=scenario.disturbance.wind, sensor=spec.sensor, seed=scenario.disturbance.seed,
                          label=label)
    return Autopilot(cfg)


def parse_rates(specs: list[str]) -> tuple[dict[str, float], dict[str, float]]:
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
                or not (math.isfinite(value) and 0.0 <= value <= 1000.0):
            raise ValueError(f"bad --rate {spec!r}: want [offboard:|gcs:]MESSAGE=HZ (0..1000), MESSAGE one of "
                             f"{', '.join(TELEMETRY_IDS)}")
        for l in links:
            rates[l][name] = value
    return rates["offboard"], rates["gcs"]


def serve(scenario_name: str, label: int, *, port_base: int | None = None, gcs: str = "default",
          lockstep: bool = False, signing_key_file: str | None = None, log_dir: str | None = None,
          duration_s: float | None = None, rates: list[str] = (), options: dict | None = None, out=sys.stdout,
          offboard_port: int | None = None) -> int:
    """options: the scenario overrides (bridge/cli/options.py, bridge/cli/disturbance_args.py):
    outer_rate_hz (lockstep: the period a setpoint advances), the network, fault and
    disturbance options: the autopilot applies --link-net to what its offboard link receives, in
    lockstep its own scheduled kill, and the disturbances to its plant. offboard_port: where the
    agent listens, if the launcher picked it (default: the port plan's)."""
    from sim.reference import load_kernels

    offboard_rates, gcs_rates = parse_rates(list(rates))
    scenario = apply_overrides(load_scenario(scenario_name), options or {})
    core = build_core(scenario, label, lockstep)
    load_kernels(scenario)  # before the clock starts (sim/reference.py)
    key = load_signing_key(signing_key_file) if signing_key_file else None
    if key is not None and readable_by_others(signing_key_file):
        print(f"formation autopilot: warning: signing key file {signing_key_file} is readable by others; "
              "chmod 600 it", file=sys.stderr)
    plan = PortPlan.for_vehicle(label, port_base, None if gcs == "off" else gcs, offboard_port)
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
    print(f"READY sysid={label + 1} offboard_port={plan.offboard_remote} "
          f"gcs_port={plan.gcs_remote if gcs_link else 'off'} offboard_local_port={off.local_port} "
          f"gcs_local_port={gcs_link.local_port if gcs_link else 'off'} local_port={off.local_port} "
          f"mode={'lockstep' if lockstep else 'realtime'} signing={'on' if key else 'off'}",
          file=out, flush=True)
    t_end = None if duration_s is None else time.monotonic() + duration_s
    try:
        if node.run(lambda: stop["flag"] or (t_end is not None and time.monotonic() >= t_end)) == "killed":
            if state is not None:
                state.flush()
            os._exit(137)  # as SIGKILL would: no clean-up (DESIGN.md "Faults", lockstep)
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
    if args.gcs not in ("default", "off"):
        host, sep, port = args.gcs.rpartition(":")
        if not sep or not port.isdigit() or not 0 < int(port) < 65536:
            print(f"formation autopilot: --gcs must be HOST:PORT or off, got {args.gcs!r}", file=sys.stderr)
            return 2
    if args.port_base is not None and not 0 <= args.port_base <= 50000:
        print(f"formation autopilot: --port-base must be in 0..50000, got {args.port_base}", file=sys.stderr)
        return 2
    try:
        return serve(args.scenario, args.vehicle, port_base=args.port_base, gcs=args.gcs,
                     lockstep=args.lockstep, signing_key_file=args.signing_key, log_dir=args.log_dir,
                     duration_s=args.duration, rates=args.rate, offboard_port=args.offboard_port,
                     options={**network_options(args), **disturbance_overrides(args),
                              **({"outer_rate_hz": args.outer_rate} if args.outer_rate is not None else {})})
    except (ScenarioError, OSError, ValueError) as exc:
        print(f"formation autopilot: {exc}", file=sys.stderr)
        return 2


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="formation autopilot", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
