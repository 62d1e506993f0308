"""`formation agent --scenario S --vehicle K`: one agent process (bridge/nodes/agent.py).

Connects to its autopilot as an offboard program connects to PX4 SITL (listens on the
offboard port, 14540 + K by default), joins the Zenoh estimate bus, engages OFFBOARD and
runs the outer loop. Its configuration (bridge/nodes/config.py AgentNodeConfig) comes from its
flags, or whole from ``--config FILE`` (the launcher writes one per child). It speaks the line
protocol of bridge/nodes/protocol.py on stdout: ``READY label=K``, ``ENGAGED``, ``PROGRESS k n``
(a few per second), ``DONE`` / ``STOPPED``, ``FAILED controller`` (its controller failed: the
error, with the vehicle, the step and the traceback, is on stderr; it exits with
ExitCode.CONTROLLER_FAILED once stopped, or after twice the link timeout). With --go-stdin it
waits after READY for a line ``GO <epoch_unix_s>`` (the swarm's t = 0).
SIGINT/SIGTERM end it cleanly: its time series is complete up to the last step.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import math
import signal
import sys
import threading
import time
from pathlib import Path

from agents.controller import ControllerError
from agents.messages import FIELDS_3
from bridge.nodes.agent import Agent
from bridge.nodes.agent_options import AgentError, AgentOptions
from bridge.nodes.lockstep_loop import StepGate
from bridge.nodes.agent_schedule import absent_windows, bus_neighbours, rejoin_holds
from bridge.nodes.config import (DEFAULT_PROFILE, EXCHANGES, LEADER_KINDS, AgentNodeConfig, ConfigError,
                                 check_host_port, read_node_document)
from bridge.nodes.protocol import FAILED_CONTROLLER, UNTIL_END, ExitCode, Order, Said
from bridge.cli.disturbance_args import add_disturbance_arguments, disturbance_overrides
from bridge.nodes.heap import freeze_startup_heap
from bridge.mavlink.link_emulation import AGENT_LINK_ID, Impairment
from bridge.mavlink.offboard_endpoint import LinkError
from bridge.mavlink.offboard import OffboardLink
from bridge.mavlink.signing import load_signing_key, readable_by_others
from bridge.cli.options import (add_controller_arguments, add_fault_arguments, add_network_arguments, controller_options,
                            network_options)
from bridge.swarm.ports import offboard_api_port
from sim.scenario import ScenarioError
from bridge.scenario.overrides import apply_overrides
from bridge.scenario.reader import load_scenario
from bridge.bus.config import BusConfig
from bridge.bus.zenoh_bus import EstimateBus
from bridge.bus.security import agent_username, read_password
from sim.faults import NEVER
from sim.reference import load_kernels

log = logging.getLogger("formation.agent")
PROGRESS_EVERY_S = 0.25  # PROGRESS lines at most this often (and at the last step)


class Stopped(BaseException):
    """Raised in the main thread by SIGINT/SIGTERM's handler. A BaseException, as
    KeyboardInterrupt is, so that no ``except Exception`` on the way (a sample's handler, a
    link's receive loop) can swallow the stop."""


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The flags; each dest is an AgentNodeConfig field, or a scenario override (config_from_args)."""
    p.add_argument("--scenario", required=True)
    p.add_argument("--vehicle", type=int, required=True, help="label K (0 = leader)")
    p.add_argument("--config", default=None, metavar="FILE",
                   help="the whole configuration as one JSON document (bridge/nodes/config.py AgentNodeConfig; the "
                        "launcher writes one per child in the run directory): the other options are not read, "
                        "--scenario and --vehicle must be the document's")
    p.add_argument("--mavlink-port", type=int, default=None, help="offboard UDP port to listen on (default 14540+K)")
    p.add_argument("--autopilot", default=None, metavar="HOST:PORT",
                   help="the autopilot's end of the offboard link; the link accepts and answers only it "
                        "(default: the sender of the first heartbeat of system K+1, component 1)")
    p.add_argument("--signing-key", default=None, metavar="FILE",
                   help="MAVLink 2 signing key of this vehicle (as `formation autopilot --signing-key`): "
                        "every packet sent is signed, every packet accepted must be")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="lockstep", action="store_true")
    mode.add_argument("--realtime", dest="lockstep", action="store_false")
    p.set_defaults(lockstep=False)
    p.add_argument("--profile", default=None, help="actuator profile (default: realistic; ideal cannot fly over MAVLink)")
    p.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    p.add_argument("--leader", choices=LEADER_KINDS, default=None, help="override the scenario's leader kind")
    p.add_argument("--out", dest="out_dir", default=None, help="directory for agent<K>.csv")
    p.add_argument("--swarm", dest="swarm_id", default=None, help="Zenoh swarm id (default: the scenario's)")
    p.add_argument("--zenoh-listen", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--zenoh-connect", action="append", default=[], metavar="ENDPOINT")
    p.add_argument("--zenoh-router", default=None, metavar="ENDPOINT", help="connect through a Zenoh router (client mode)")
    p.add_argument("--zenoh-tls-ca", default=None, metavar="FILE",
                   help="TLS to the router (tls/... endpoint): the CA that signed its certificate (formation certs)")
    p.add_argument("--zenoh-auth", default=None, metavar="FILE",
                   help="user:password lines; this agent logs in to the router as agent<K> with its line")
    p.add_argument("--clock-offset", dest="clock_offset_s", type=float, default=AgentNodeConfig.clock_offset_s,
                   metavar="S", help="real time: add S seconds to this host's wall clock (emulates unsynchronised "
                                     "hosts)")
    p.add_argument("--max-clock-skew", dest="max_clock_skew_s", type=float, default=AgentNodeConfig.max_clock_skew_s,
                   metavar="S", help="real time through a router: refuse to engage if this host's clock is more "
                                     "than S seconds off the router's (default 0.01; 0: do not check)")
    p.add_argument("--start-timeout", dest="start_timeout_s", type=float, default=AgentNodeConfig.start_timeout_s,
                   metavar="S", help="wall seconds to wait for the neighbours' first messages (they may run on "
                                     "other hosts)")
    p.add_argument("--go-stdin", action="store_true", help="wait for 'GO <epoch>' on stdin after READY")
    p.add_argument("--control-stdin", action="store_true",
                   help="after GO, read commands on stdin: 'UNTIL STEP|end' (lockstep: take only the steps before "
                        "STEP, printing 'PAUSED STEP' when there), 'QUERY' (print 'STATE <json>': the latest "
                        "telemetry and message); the launcher's Python API (bridge/api.py) speaks it")
    p.add_argument("--until-step", type=int, default=None, metavar="STEP",
                   help="with --control-stdin, lockstep: start held before STEP (until an UNTIL line)")
    p.add_argument("--epoch", dest="epoch_unix_s", type=float, default=None,
                   help="real time: the swarm's t = 0 (unix seconds)")
    p.add_argument("--link-timeout", dest="link_timeout_s", type=float, default=AgentNodeConfig.link_timeout_s,
                   help="wall seconds before a silent peer is an error")
    p.add_argument("--autopilot-timeout", dest="autopilot_timeout_s", type=float,
                   default=AgentNodeConfig.autopilot_timeout_s,
                   help="wall seconds to keep retrying (with back-off) an autopilot that does not answer")
    p.add_argument("--outer-rate", type=float, default=None, metavar="HZ", help="override time.outer_rate_hz")
    p.add_argument("--exchange", choices=EXCHANGES, default=None, help="override observer.exchange")
    add_network_arguments(p, link=True)
    add_fault_arguments(p)
    add_controller_arguments(p)
    add_disturbance_arguments(p)
    p.add_argument("--join-step", default="0", metavar="STEP|never",
                   help="a replacement agent (its series and logs go on after the killed one's). Lockstep: it keeps its "
                        "vehicle on the swarm's clock and joins at STEP (never: only keeps the clock); the launcher "
                        "starts one after a scheduled kill. Real time: a restart, joining the flying swarm")


def config_from_args(args: argparse.Namespace) -> AgentNodeConfig:
    """The configuration the flags give (ConfigError, ScenarioError naming what is wrong)."""
    named = {"profile": args.profile or DEFAULT_PROFILE, "duration_s": args.duration, "leader_kind": args.leader,
             "outer_rate_hz": args.outer_rate, "exchange": args.exchange}
    overrides = {**{k: v for k, v in named.items() if v is not None}, **network_options(args),
                 **controller_options(args), **disturbance_overrides(args)}
    if args.join_step == "never":
        join_step = None
    else:
        try:
            join_step = int(args.join_step)
        except ValueError:
            raise ConfigError("--join-step", f"must be a step >= 0 or 'never', got {args.join_step!r}") from None
    fields = {f.name for f in dataclasses.fields(AgentNodeConfig)} - {"overrides", "join_step", "scenario", "vehicle"}
    return AgentNodeConfig(scenario=args.scenario, vehicle=args.vehicle, overrides=overrides, join_step=join_step,
                           **{name: (tuple(v) if isinstance(v := getattr(args, name), list) else v) for name in fields})


def node_config(args: argparse.Namespace) -> AgentNodeConfig:
    """--config's document, or the configuration of the flags."""
    if args.config is None:
        return config_from_args(args)
    return read_node_document(AgentNodeConfig, args.config, args.scenario, args.vehicle)


def connect_autopilot(link: OffboardLink, total_s: float) -> None:
    """Wait for the heartbeat, retrying with back-off and saying so."""
    wait, deadline = 1.5, time.monotonic() + total_s  # first try: one heartbeat period (1 Hz) and a half
    while True:
        try:
            link.wait_heartbeat(min(wait, max(deadline - time.monotonic(), 0.1)))
            return
        except LinkError:
            if time.monotonic() >= deadline:
                raise
            log.warning("agent %d: autopilot not answering on udp %d yet, retrying (%.1f s)", link.label, link.port, wait)
            wait = min(wait * 2, 4.0)


_SAY = threading.Lock()


def say(line: str) -> None:
    """One line for the launcher on stdout (whole, whichever thread says it)."""
    with _SAY:
        print(line, flush=True)


def state_of(agent: Agent) -> dict:
    """What QUERY answers: the agent's last step, its vehicle's latest telemetry (None for the
    virtual leader), its latest published message, and the neighbours it trusts."""
    tel = agent.link.telemetry if agent.link is not None else None
    msg = agent._last_published
    offset = agent.clock.offset_s  # real time: the autopilot's clock to the swarm's (0 in lockstep)
    offset = offset if (not agent.opt.lockstep and math.isfinite(offset)) else 0.0
    return {"label": agent.label, "step": agent.step, "t_s": agent.now_s,
            "telemetry": None if tel is None else {"time_boot_ms": tel.time_boot_ms,
                                                   "t_s": tel.time_boot_ms / 1000.0 + offset,
                                                   "p_enu_m": list(tel.p_enu_m), "v_enu_mps": list(tel.v_enu_mps),
                                                   "att_rad": list(tel.att_rad)},
            "message": None if msg is None else {"label": msg.label, "step": msg.step, "t_s": msg.t_s,
                                                 **{n: list(v) for n, v in zip(FIELDS_3, msg.xyz)},
                                                 "payload": list(msg.payload)},
            "trusted": sorted(agent.trust.trusted) if agent.trust is not None else []}


def start_commands(agent: Agent, until_step: int | None) -> None:
    """--control-stdin: a thread that reads the launcher's orders (UNTIL, QUERY) after GO."""
    if until_step is not None:
        agent.gate = StepGate(until_step, lambda k: say(f"{Said.PAUSED.value} {k}"))
    elif agent.opt.lockstep:
        agent.gate = StepGate(math.inf, lambda k: say(f"{Said.PAUSED.value} {k}"))

    def read() -> None:
        for line in sys.stdin:
            words = line.split()
            if not words:
                continue
            if words[0] == Order.UNTIL.value and len(words) == 2 and agent.gate is not None:
                agent.gate.allow(math.inf if words[1] == UNTIL_END else int(words[1]))
            elif words[0] == Order.QUERY.value:
                say(f"{Said.STATE.value} " + json.dumps(state_of(agent)))
        if agent.gate is not None:  # the launcher is gone: nothing will move the gate again
            agent.gate.allow(math.inf)

    threading.Thread(target=read, name="commands", daemon=True).start()


def bus_config(cfg: AgentNodeConfig, swarm_id: str) -> BusConfig:
    """The agent's Zenoh session: a peer of the mesh, or a client of the router (TLS, login)."""
    security = {}
    if cfg.zenoh_tls_ca:
        if not Path(cfg.zenoh_tls_ca).is_file():
            raise ValueError(f"--zenoh-tls-ca: no such file {cfg.zenoh_tls_ca}")
        security["tls_root_ca"] = str(Path(cfg.zenoh_tls_ca).resolve())
    if cfg.zenoh_auth:
        security["username"] = agent_username(cfg.vehicle)
        security["password"] = read_password(cfg.zenoh_auth, security["username"])
    if cfg.zenoh_router:
        return BusConfig(swarm_id=cfg.swarm_id or swarm_id, mode="client", connect=(cfg.zenoh_router,), **security)
    return BusConfig(swarm_id=cfg.swarm_id or swarm_id, listen=cfg.zenoh_listen, connect=cfg.zenoh_connect, **security)


def wait_for_go(epoch: float | None) -> tuple[bool, float | None]:
    """--go-stdin: read ``GO <epoch>``; (False, _) if stdin gave anything else or closed."""
    line = sys.stdin.readline().split()
    if not line or line[0] != Order.GO.value:
        return False, epoch
    return True, float(line[1]) if len(line) > 1 else epoch


def linger_after_controller_failure(link_timeout_s: float) -> None:
    """Stay (bus open, liveliness token kept) until the launcher stops the run, at most twice
    the link timeout: the neighbours wait for this agent's next step rather than fly on without
    it, so the run stops at the step that failed."""
    try:
        deadline = time.monotonic() + 2.0 * link_timeout_s
        while time.monotonic() < deadline:
            time.sleep(0.05)
    except Stopped:
        pass


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s agent%(label)s %(levelname)s %(message)s"
                        .replace("%(label)s", str(args.vehicle)), stream=sys.stderr)
    try:
        cfg = node_config(args)
        s = apply_overrides(load_scenario(cfg.scenario), cfg.overrides)
        s.vehicle(cfg.vehicle)
    except (ScenarioError, ConfigError) as exc:
        print(f"formation agent: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    return serve(cfg, s)


def serve(cfg: AgentNodeConfig, s) -> int:
    """Run agent ``cfg.vehicle`` of scenario ``s`` (overrides applied) to its end or its stop."""
    stopping = []

    def on_signal(_sig, _frame):
        # Only the first signal stops the agent: a second one (the launcher's SIGTERM after
        # its parent-death signal, say) must not break into the clean-up below, or the Zenoh
        # session stays open and its threads keep the process alive, orphaned.
        if not stopping:
            stopping.append(True)
            raise Stopped()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    label = cfg.vehicle
    try:
        autopilot = check_host_port("--autopilot", cfg.autopilot) if cfg.autopilot else None
        key = load_signing_key(cfg.signing_key) if cfg.signing_key else None
    except (OSError, ValueError) as exc:
        print(f"formation agent: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    if cfg.signing_key and readable_by_others(cfg.signing_key):
        log.warning("signing key file %s is readable by others; chmod 600 it", cfg.signing_key)
    try:
        bus_cfg = bus_config(cfg, s.swarm_id)
    except (OSError, ValueError) as exc:
        print(f"formation agent: {exc}", file=sys.stderr)
        return ExitCode.USAGE
    virtual = label == 0 and s.leader_kind == "virtual"
    neighbours = bus_neighbours(s, label, cfg.lockstep)
    try:
        load_kernels(s)  # before the clock starts (sim/reference.py)
    except ControllerError as exc:
        print(f"formation agent {label}: {exc}", file=sys.stderr)
        return ExitCode.CONTROLLER_FAILED
    dt = 1.0 / s.outer_rate_hz
    offset_s = cfg.clock_offset_s
    # Messages stamped past the run's end (lockstep) or well past now (real time, set at GO) are refused.
    bus = EstimateBus(bus_cfg, label, neighbours, dt_s=dt, clock=(lambda: s.duration_s) if cfg.lockstep else None,
                      future_s=3 * dt if cfg.lockstep else 1.0, lockstep=cfg.lockstep,
                      network=s.network if label != 0 else None,  # the leader only reads its children's clock
                      absent=absent_windows(s, neighbours) if cfg.lockstep else None,
                      wall_clock=lambda: time.time() + offset_s,
                      rejoin_holds=rejoin_holds(s, label) if cfg.lockstep else (),
                      hold_timeout_s=max(cfg.link_timeout_s, 30.0))
    impairment = None if s.link_network.clean else Impairment(s.link_network, sender=label,
                                                              receiver=AGENT_LINK_ID + label)
    link = None if virtual else OffboardLink(cfg.mavlink_port or offboard_api_port(label), label,
                                             autopilot=autopilot, signing_key=key, impairment=impairment,
                                             exact_pairing=cfg.lockstep)
    agent = None
    try:
        bus.open()
        if link is not None:
            link.open()
            connect_autopilot(link, cfg.autopilot_timeout_s)
        say(f"{Said.READY.value} label={label}")
        epoch = cfg.epoch_unix_s
        if cfg.go_stdin:
            go, epoch = wait_for_go(epoch)
            if not go:
                say(Said.STOPPED.value)
                return ExitCode.OK
        if not cfg.lockstep:
            t0 = time.time() if epoch is None else epoch
            bus.clock = lambda: time.time() + offset_s - t0
        opts = AgentOptions(lockstep=cfg.lockstep, duration_s=s.duration_s,
                            out_dir=Path(cfg.out_dir) if cfg.out_dir else None,
                            epoch_unix_s=epoch, link_timeout_s=cfg.link_timeout_s,
                            join_step=NEVER if cfg.join_step is None else cfg.join_step,
                            clock_offset_s=cfg.clock_offset_s, start_timeout_s=cfg.start_timeout_s,
                            max_clock_skew_s=cfg.max_clock_skew_s)
        agent = Agent(s, label, bus, link, opts)
        if cfg.control_stdin:
            start_commands(agent, cfg.until_step if cfg.lockstep else None)
        last = [0.0]

        def progress(k, n):
            now = time.monotonic()
            if now - last[0] > PROGRESS_EVERY_S or k == n:
                last[0] = now
                say(f"{Said.PROGRESS.value} {k} {n}")

        freeze_startup_heap()
        say(Said.ENGAGED.value)
        if cfg.lockstep:
            agent.run_lockstep(progress)
        else:
            agent.run_realtime(progress)
        say(Said.DONE.value)
        return ExitCode.OK
    except Stopped:
        say(Said.STOPPED.value)
        return ExitCode.OK
    except ControllerError as exc:
        log.error("agent %d: the controller failed: %s", label, exc.what)
        print(f"formation agent {label}: {exc}", file=sys.stderr, flush=True)
        say(FAILED_CONTROLLER)
        linger_after_controller_failure(cfg.link_timeout_s)
        return ExitCode.CONTROLLER_FAILED
    except (AgentError, LinkError) as exc:
        print(f"formation agent {label}: {exc}", file=sys.stderr)
        return ExitCode.ERROR
    finally:
        stopping.append(True)
        try:
            if agent is not None:
                agent.close()
            if link is not None:
                link.close()
        finally:
            bus.close()
