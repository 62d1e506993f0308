"""The swarm launcher: one autopilot and one agent process per vehicle, started, watched
and stopped by PID.

Order: check the scenario and the ports, start the autopilots (each says ``READY ...`` with its
ports), start the agents (each connects to its autopilot and the Zenoh mesh, says ``READY``),
then send every agent ``GO <epoch>`` on stdin so they engage together (the words:
bridge/nodes/protocol.py). What each child is given is planned from the run's configuration
(bridge/swarm/config.py RunConfig) by bridge/swarm/plan.py; starting and reading the children is
bridge/swarm/children.py; faults are carried out by bridge/swarm/fault_runner.py.

A child that fails (exits non-zero, or an autopilot that exits before the end) is named, with
the tail of its log, in ``failures``; the rest of the swarm keeps flying unless the run asked to
stop on the first failure. Every child gets PR_SET_PDEATHSIG (on the fork server, which has it
on the launcher), so none outlives a launcher that is killed; on Ctrl-C or the end, agents get
SIGTERM first (they flush their series), then the autopilots (they flush their tlogs), then
SIGKILL for anything left after a grace period.
"""
from __future__ import annotations

import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from bridge.nodes.protocol import ExitCode, Order, Said, go_line, ready_fields, until_line
from bridge.runs.host_load import cpu_ticks
from bridge.swarm.children import Child, LaunchError, RunJson, Starter, await_line, drain, handle_line, send
from bridge.swarm.config import RunConfig
from bridge.swarm.fault_runner import FaultRunner
from bridge.swarm.plan import (ChildSpec, gcs_argument, host_labels, plan_agents, plan_autopilots, run_meta,
                               vehicle_labels)
from bridge.swarm.ports import (PortInUse, PortPlan, PortPlanError, check_port_plan, check_udp_ports_free,
                                free_tcp_ports, free_udp_ports, gcs_port)
from sim.scenario import Scenario

READY_TIMEOUT_S = 90.0  # a child that does not say READY this long after its start has failed
GO_DELAY_S = 2.0  # GO's epoch: this long after the last agent is ready (every agent reads GO before it)
STOP_GRACE_S = 5.0  # SIGTERM, then this long, then SIGKILL
QUERY_TIMEOUT_S = 10.0
CONTROLLER_TAIL_LINES = 60  # of a failed controller's agent log: its traceback


# What a run writes into its directory (the launcher, the agents, the autopilots, formation run); keys/
# (signing keys) is left alone.
RUN_OUTPUT = re.compile(r"(agent\d+(\.csv|_timing\.csv|_trust\.csv|_inputs\.json|(-\d+)?\.stderr)"
                        r"|autopilot\d+(-\d+)?\.stderr|vehicle\d+(\.log|\.tlog|_truth\.csv)"
                        r"|(agent|autopilot)\d+(-\d+)?\.config\.json|run\.json|summary\.json|faults\.json|fork_server\.stderr)")


def clear_earlier_run(out: Path) -> list[str]:
    """Remove what an earlier run left in ``out`` (only files a run writes, RUN_OUTPUT); returns
    their names. A reused run directory must not mix runs: the files of labels this run does not
    have would stay, and the report and the step-clock speed (every agent*_timing.csv) read them."""
    gone = []
    for path in sorted(out.iterdir()):
        if path.is_file() and RUN_OUTPUT.fullmatch(path.name):
            path.unlink()
            gone.append(path.name)
    return gone


class Swarm:
    """One host's part of a swarm: its children, from start to stop (the module docstring)."""

    def __init__(self, config: RunConfig, scenario: Scenario, *, out_dir: Path, vehicles: list[int] | None = None,
                 signing_keys: dict[int, str] | None = None, ready_timeout_s: float = READY_TIMEOUT_S,
                 python: str = sys.executable) -> None:
        self.config = config
        self.s = scenario
        self.lockstep = config.lockstep
        self.out = out_dir
        self.ready_timeout_s = ready_timeout_s
        self.vehicles = None if vehicles is None else sorted(vehicles)  # None: every label; else this host's
        self.signing_keys = dict(signing_keys or {})  # label -> key file, for its autopilot and its agent
        self.children: list[Child] = []
        self.gcs_port: int | None = None
        self.failures: list[dict] = []  # {"process", "code", "why"}: children that failed
        self.epoch: float | None = None
        self.cpu_ticks_at_go: tuple[int, ...] | None = None  # the machine's CPU counters at GO (bridge/runs/host_load.py)
        self.current: dict[str, Child] = {}  # "agent2", "autopilot3" -> its process now
        self.expected_exit: set[str] = set()  # children (by name: agent2, agent2-1, ...) a scheduled kill ends
        self.gate_step: int | None = None  # lockstep, control_stdin: the step the agents are held before
        self.stopping = threading.Event()  # set by stop(): threads that started children may end
        self.run_json = RunJson(out_dir / "run.json")
        self.faults = FaultRunner(self)
        self._agent_specs: dict[int, ChildSpec] = {}
        self._lock = threading.Lock()
        self._starter = Starter(out_dir, scenario, python, config.spawn, ready_timeout_s)

    @property
    def faults_done(self) -> list[dict]:
        return self.faults.done

    # -- starting --------------------------------------------------------------------------
    def _spawn(self, spec: ChildSpec) -> Child:
        n = sum(c.role == spec.name for c in self.children)
        child = self._starter.start(spec, n)
        with self._lock:
            self.children.append(child)
            self.current[spec.name] = child
        self.run_json.update(pids=self.pids())  # as soon as it starts (so a watcher can check them)
        return child

    def _ports(self, vehicles: list[int]) -> tuple[int, dict[int, int]]:
        """The ground-station port and, with port base 0, each vehicle's offboard port picked free;
        LaunchError if the plan clashes or a fixed port is taken (bridge/swarm/ports.py)."""
        base, gcs = self.config.port_base, self.config.gcs_destination
        gcs_local = None if gcs is None else ("default" if gcs == "default" else self._local_gcs_port())
        try:
            check_port_plan(vehicles, base, gcs_local)
        except PortPlanError as exc:
            raise LaunchError(f"port plan: {exc}") from None
        if base == 0:  # every free port picked at once, so that no two are the same
            gcs_at, *ports = free_udp_ports(len(vehicles) + 1)
            return gcs_at, dict(zip(vehicles, ports))
        try:
            check_udp_ports_free({port: f"vehicle {k} {what}" for k in vehicles
                                  for port, what in PortPlan.for_vehicle(k, base).bound_ports().items()})
        except PortInUse as exc:
            raise LaunchError(str(exc)) from None
        return gcs_port(base), {}

    def start(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        stale = clear_earlier_run(self.out)
        if stale:
            print(f"formation run: removed {len(stale)} files of an earlier run in {self.out} "
                  f"({', '.join(stale[:3])}{', ...' if len(stale) > 3 else ''})", file=sys.stderr, flush=True)
        cfg, s = self.config, self.s
        labels = host_labels(s, self.vehicles)
        vehicles = vehicle_labels(s, labels)
        gcs_at, free_offboard = self._ports(vehicles)
        self.gcs_port = None if cfg.gcs_destination is None else gcs_at
        gcs = gcs_argument(cfg, gcs_at)
        self.run_json.update(**run_meta(cfg, s, labels, gcs, list(self.signing_keys), time.time()))
        fork_server_pid = self._starter.start_fork_server()
        if fork_server_pid is not None:
            self.run_json.update(fork_server_pid=fork_server_pid)
        pending = [self._spawn(spec) for spec in plan_autopilots(
            cfg, vehicles, out_dir=self.out, gcs=gcs, signing_keys=self.signing_keys, offboard_ports=free_offboard)]
        autopilot_ports = {}
        for child in pending:
            fields = ready_fields(await_line(child, Said.READY, self.ready_timeout_s))
            autopilot_ports[child.spec.label] = (int(fields["offboard_port"]), int(fields["offboard_local_port"]))
        self.run_json.update(offboard_ports={str(k): p[0] for k, p in autopilot_ports.items()})  # where each agent listens
        mesh_ports = None if cfg.zenoh_router else free_tcp_ports(len(labels))
        specs = plan_agents(cfg, s, labels, out_dir=self.out, signing_keys=self.signing_keys,
                            autopilot_ports=autopilot_ports, mesh_ports=mesh_ports)
        if mesh_ports is not None:
            self.run_json.update(zenoh_listen={str(a.label): list(a.config.zenoh_listen) for a in specs})
        self._agent_specs = {a.label: a for a in specs}
        agents = [self._spawn(spec) for spec in specs]
        for child in agents:
            await_line(child, Said.READY, self.ready_timeout_s)

    def _local_gcs_port(self) -> int | None:
        """The port of a --gcs HOST:PORT on this host (it then shares the port space), else None."""
        host, _, port = self.config.gcs.rpartition(":")
        return int(port) if host in ("127.0.0.1", "localhost", "") and port.isdigit() else None

    def go(self, delay_s: float = GO_DELAY_S, epoch: float | None = None) -> float:
        """Send every agent GO with the swarm's t = 0: ``epoch`` (unix s; the same on every host
        of a swarm that spans several), or ``delay_s`` from now."""
        epoch = time.time() + delay_s if epoch is None else epoch
        self.epoch = epoch
        self.cpu_ticks_at_go = cpu_ticks()
        for child in self.agents():
            child.proc.stdin.write(go_line(epoch) + "\n")
            child.proc.stdin.flush()
        if self.s.faults and not self.lockstep:
            self.faults.start_realtime()
        return epoch

    def restart_agent(self, label: int, join_step: int | None, what: str) -> Child:
        """A new process for agent ``label`` that joins at ``join_step`` (None: never), engaged at
        the swarm's epoch and gate; a failure to come up is recorded as ``what``."""
        child = self._spawn(self._agent_specs[label].joining_at(join_step))
        try:
            await_line(child, Said.READY, self.ready_timeout_s)
            child.proc.stdin.write(go_line(self.epoch) + "\n" + self._gate_line())
            child.proc.stdin.flush()
        except (LaunchError, OSError) as exc:
            self._fail(child.name, child.proc.poll(), f"{what}: {exc}")
        return child

    # -- faults ----------------------------------------------------------------------------
    def signal(self, name: str, sig: int) -> int | None:
        """Send ``sig`` to the current process of ``name`` (agent2, autopilot3); its PID, or None."""
        child = self.current.get(name)
        if child is None or child.proc.poll() is not None:
            return None
        try:
            os.kill(child.proc.pid, sig)
        except ProcessLookupError:
            return None
        return child.proc.pid

    def inject(self, fault) -> None:
        """Real time: carry out a fault (sim/faults.py Fault) at its t (now, if that is past), as
        a scheduled one is. Lockstep faults are part of the schedule every agent reads at start
        (deterministic, docs/design/faults-network.md): give them with the scenario's options instead."""
        if self.lockstep:
            raise LaunchError(f"fault {fault}: in lockstep a fault is part of the schedule every agent reads at "
                              "start; give it as an option of the run (--fault, fault=[...])")
        if self.epoch is None:
            raise LaunchError("inject a fault once the swarm is engaged (after go)")
        self.faults.inject(fault)

    def _fail(self, name: str, code, why: str, controller: bool = False) -> None:
        """Record a failed child; raise LaunchError (the run stops) if the run asked to stop on a
        failure, and whatever it asked when its controller failed."""
        with self._lock:
            if any(f["process"] == name for f in self.failures):
                return
            self.failures.append({"process": name, "code": code, "why": why})
        print(f"formation run: {name} failed (exit code {code}): {why}", file=sys.stderr, flush=True)
        if controller:
            raise LaunchError(f"{name}: its controller failed (exit code {code}):\n{why}")
        if self.config.stop_on_failure:
            raise LaunchError(f"{name} exited with code {code}:\n{why}")

    def agents(self) -> list[Child]:
        return [c for c in self.children if c.is_agent]

    # -- running ---------------------------------------------------------------------------
    def _gate_line(self) -> str:
        """What a newly engaged agent is sent after GO: the gate of the others (``run_until``)."""
        return "" if self.gate_step is None else until_line(self.gate_step) + "\n"

    def run_until(self, step: int | None, progress=None, poll_s: float = 0.02) -> None:
        """Lockstep, agents started with control_stdin: let every agent take the steps before
        ``step`` (None: all of them) and wait until each is held there, done, or ended."""
        self.gate_step = step
        for child in self.agents():
            if child.proc.poll() is None:
                send(child, until_line(step))
        self.wait(progress, poll_s, until_step=step)

    def query(self, label: int, timeout_s: float = QUERY_TIMEOUT_S) -> dict:
        """The latest state of agent ``label`` (an agent started with control_stdin): its last
        step, its vehicle's telemetry, its latest message, the neighbours it trusts."""
        child = self.current.get(f"agent{label}")
        if child is None or child.proc.poll() is not None:
            raise LaunchError(f"agent {label} is not running")
        child.state_event.clear()
        send(child, Order.QUERY.value)
        deadline = time.monotonic() + timeout_s
        while not child.state_event.is_set():
            drain(child)
            if child.state_event.is_set():
                break
            if child.proc.poll() is not None or time.monotonic() > deadline:
                raise LaunchError(f"agent {label} did not answer QUERY (exit code {child.proc.poll()})")
            try:
                handle_line(child, child.lines.get(timeout=0.05))
            except queue.Empty:
                pass
        return child.state

    def poll(self, until_step: int | None = None) -> list[Child]:
        """One look at every child: read their lines, name those that ended (a scheduled kill
        gets its lockstep replacement; a failure is recorded in ``failures``). Returns the agents
        still running (with until_step: and not held before it). Raises LaunchError on a failure
        if the run asked to stop on it, and on a controller's failure (agents/controller.py)
        whatever it asked."""
        for child in list(self.children):
            drain(child)
            if child.controller_failed and not child.done:  # it waits, alive, for the run to stop
                child.done = True
                self._fail(child.name, ExitCode.CONTROLLER_FAILED, child.tail(CONTROLLER_TAIL_LINES), controller=True)
            code = child.proc.poll()
            if code is None or child.exited:
                continue
            child.exited = True
            if child.name in self.expected_exit or (self.lockstep and code == ExitCode.KILLED):  # a scheduled kill
                child.done = True
                if self.lockstep and child.is_agent:
                    self.faults.lockstep_replacement(child.spec.label)
            elif child.is_agent and code == ExitCode.OK:
                child.done = True
            elif child.is_agent and code == ExitCode.CONTROLLER_FAILED:
                child.done = True
                self._fail(child.name, code, child.tail(CONTROLLER_TAIL_LINES), controller=True)
            elif not child.done or not child.is_agent:
                child.done = True
                self._fail(child.name, code, child.tail())
        live = [c for c in self.agents() if not c.done]
        if until_step is not None:
            live = [c for c in live if c.paused_at != until_step]
        return live

    def wait(self, progress=None, poll_s: float = 0.1, until_step: int | None = None) -> None:
        """Until every agent is done (said DONE, or ended: as scheduled, or failing), or, with
        until_step, held before that step (``run_until``). Raises as ``poll`` does."""
        while True:
            live = self.poll(until_step)
            if not live:
                return
            k = min(c.last_progress[0] for c in live)
            if self.lockstep:
                self.faults.lockstep_autopilot_stops(k)
            if progress is not None:
                progress(k, max(c.last_progress[1] for c in self.agents()))
            time.sleep(poll_s)

    # -- stopping --------------------------------------------------------------------------
    def stop(self, grace_s: float = STOP_GRACE_S) -> None:
        self.stopping.set()
        for group in (self.agents(), [c for c in self.children if not c.is_agent]):
            for child in group:
                if child.proc.poll() is None:
                    try:
                        os.kill(child.proc.pid, signal.SIGCONT)  # a stopped process takes SIGTERM only once resumed
                        os.kill(child.proc.pid, signal.SIGTERM)
                    except ProcessLookupError:
                        pass
            deadline = time.monotonic() + grace_s
            for child in group:
                try:
                    child.proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
                except subprocess.TimeoutExpired:
                    os.kill(child.proc.pid, signal.SIGKILL)
                    child.proc.wait()
        for child in self.children:
            for stream in (child.proc.stdin, child.proc.stdout):
                try:
                    stream.close()
                except (OSError, ValueError):
                    pass
        self._starter.close()

    def pids(self) -> list[int]:
        return [c.proc.pid for c in self.children]

    def processes_left(self) -> int:
        """Children still alive (after ``stop`` this must be 0)."""
        return sum(c.proc.poll() is None for c in self.children)
