"""The swarm launcher: one autopilot and one agent process per vehicle, started, watched
and stopped by PID.

Order: check the scenario and the ports, start the autopilots (each prints ``READY ...``),
start the agents (each connects to its autopilot and the Zenoh mesh, prints ``READY``),
then send every agent ``GO <epoch>`` on stdin so they engage together. A child that fails
(exits non-zero, or an autopilot that exits before the end) is named, with the tail of its
log, in ``failures``; the rest of the swarm keeps flying unless the run asked to stop on the
first failure. Children are forks of one fork server (bridge/swarm/fork_server.py; ``spawn="exec"``:
new interpreters). Every child gets PR_SET_PDEATHSIG (on the fork server, which has it on the
launcher), so none outlives a launcher that is killed;
on Ctrl-C or the end, agents get SIGTERM first (they flush their series), then the autopilots
(they flush their tlogs), then SIGKILL for anything left after a grace period.

Scheduled faults (sim/faults.py) are carried out here and recorded in ``faults.json`` with
their sim and wall times. Real time: the real signals at the wall time of t (SIGKILL; SIGSTOP
then SIGCONT; a new agent process for a restart). Lockstep (deterministic, DESIGN.md
"Faults"): a killed agent or autopilot ends itself at its step, a stopped agent stays silent on
its own; a killed agent's vehicle is kept on the swarm's clock by a replacement agent process,
started at once, which joins at the restart's step (or never); a stopped autopilot gets
SIGSTOP/SIGCONT when the swarm reaches its step (its agent waits: the result does not change).
"""
from __future__ import annotations

import json
import os
import queue
import re
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from bridge.nodes.agent import CONTROLLER_EXIT_CODE
from bridge.scenario.controller_loader import child_python_path
from bridge.cli.disturbance_args import disturbance_flags
from bridge.swarm.fork_server import SPAWN_MODES, ForkedProcess, ForkServer, ForkServerError, die_with_parent
from bridge.runs.host_load import cpu_ticks
from bridge.runs.json_file import write_json
from bridge.cli.options import option_argv
from bridge.swarm.ports import PortInUse, PortPlan, PortPlanError, check_port_plan, check_udp_ports_free, free_tcp_ports, free_udp_ports, gcs_port
from bridge.bus.zenoh_bus import peer_mesh_configs
from sim.scenario import Scenario


class LaunchError(RuntimeError):
    """The swarm could not start or a child failed; the message names it and why."""


# What a run writes into its directory (the launcher, the agents, the autopilots, cmd_run); keys/
# (signing keys) is left alone.
RUN_OUTPUT = re.compile(r"(agent\d+(\.csv|_timing\.csv|_trust\.csv|_inputs\.json|(-\d+)?\.stderr)"
                        r"|autopilot\d+(-\d+)?\.stderr|vehicle\d+(\.log|\.tlog|_truth\.csv)"
                        r"|run\.json|summary\.json|faults\.json|fork_server\.stderr)")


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


@dataclass
class Child:
    name: str  # "autopilot1", "agent0"
    proc: subprocess.Popen | ForkedProcess
    stderr_path: Path
    lines: "queue.Queue[str]" = field(default_factory=queue.Queue)
    done: bool = False
    last_progress: tuple[int, int] = (0, 1)
    role: str = ""  # "agent2": every process of that vehicle's agent (a restart is a new one)
    exited: bool = False
    paused_at: int | None = None  # lockstep, --control-stdin: the step it is held before (PAUSED)
    controller_failed: bool = False  # it said FAILED controller
    state: dict | None = None  # its latest answer to QUERY (STATE)
    state_event: threading.Event = field(default_factory=threading.Event)

    def tail(self, n: int = 8) -> str:
        try:
            return "\n".join(self.stderr_path.read_text().splitlines()[-n:])
        except OSError:
            return ""


def _reader(child: Child) -> None:
    for line in child.proc.stdout:
        child.lines.put(line.rstrip("\n"))


class Swarm:
    def __init__(self, scenario_ref: str, scenario: Scenario, *, lockstep: bool, out_dir: Path,
                 overrides: dict, port_base: int | None = None, gcs: str | None = "default",
                 ready_timeout_s: float = 90.0, python: str = sys.executable,
                 zenoh_router: str | None = None, vehicles: list[int] | None = None,
                 signing_keys: dict[int, str] | None = None, agent_args: list[str] = (),
                 stop_on_failure: bool = False, link_timeout_s: float | None = None, spawn: str = "fork") -> None:
        if spawn not in SPAWN_MODES:
            raise ValueError(f"spawn must be one of {SPAWN_MODES}, got {spawn!r}")
        self.ref = scenario_ref
        self.s = scenario
        self.lockstep = lockstep
        self.out = out_dir
        self.overrides = overrides
        self.port_base = port_base
        self.gcs = gcs
        self.ready_timeout_s = ready_timeout_s
        self.python = python
        self.children: list[Child] = []
        self.gcs_port: int | None = None
        self.zenoh_router = zenoh_router  # None: a peer mesh on 127.0.0.1; else every agent a client of it
        self.vehicles = None if vehicles is None else sorted(vehicles)  # None: every label; else this host's
        self.signing_keys = dict(signing_keys or {})  # label -> key file, for its autopilot and its agent
        self.agent_args = list(agent_args)  # given to every agent (Zenoh TLS and credentials, clock offset)
        self.stop_on_failure = stop_on_failure
        self.link_timeout_s = link_timeout_s  # the agents' watchdog (None: theirs)
        self.failures: list[dict] = []  # {"process", "code", "why"}: children that failed
        self.faults_done: list[dict] = []  # what faults.json records
        self.epoch: float | None = None
        self.cpu_ticks_at_go: tuple[int, ...] | None = None  # the machine's CPU counters at GO (bridge/runs/host_load.py)
        self._agent_argv: dict[int, list[str]] = {}
        self._current: dict[str, Child] = {}  # "agent2", "autopilot3" -> its process now
        self._expected_exit: set[str] = set()  # children (by name: agent2, agent2-1, ...) a scheduled kill ends
        self.gate_step: int | None = None  # lockstep, --control-stdin: the step the agents are held before
        self._lock = threading.Lock()
        self._stopping = threading.Event()  # set by stop(): threads that started children may end
        self.spawn = spawn  # "fork": children are forks of one fork server (bridge/swarm/fork_server.py); "exec": new interpreters
        self._forks: ForkServer | None = None

    # -- starting --------------------------------------------------------------------------
    def _record_pids(self) -> None:
        """run.json lists every child's PID as soon as it starts (so a watcher can check them)."""
        path = self.out / "run.json"
        meta = json.loads(path.read_text())
        meta["pids"] = self.pids()
        write_json(path, meta)

    def _spawn(self, name: str, argv: list[str]) -> Child:
        n = sum(c.role == name for c in self.children)
        err = self.out / (f"{name}.stderr" if n == 0 else f"{name}-{n}.stderr")
        command = [self.python, "-m", "bridge.cli", *argv]
        with open(err, "w") as stderr:
            if self._forks is not None:
                try:
                    proc = self._forks.spawn(argv, stderr)
                except ForkServerError as exc:
                    raise LaunchError(f"{name}: {exc}") from None
            else:
                proc = subprocess.Popen(command, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=stderr, text=True,
                                        bufsize=1, preexec_fn=die_with_parent, cwd=os.getcwd(), env=self._child_env())
        child = Child(name if n == 0 else f"{name}-{n}", proc, err, role=name)
        threading.Thread(target=_reader, args=(child,), daemon=True).start()
        with self._lock:
            self.children.append(child)
            self._current[name] = child
        self._record_pids()
        return child

    def _start_fork_server(self, meta: dict) -> None:
        """spawn="fork": the server every child is forked from (bridge/swarm/fork_server.py). If it does
        not start, the children are new interpreters, as with spawn="exec" (said on stderr)."""
        if self.spawn != "fork" or self._forks is not None:
            return
        try:
            self._forks = ForkServer(self.python, self.s, self.out / "fork_server.stderr", env=self._child_env(),
                                     ready_timeout_s=self.ready_timeout_s)
        except (ForkServerError, OSError) as exc:
            print(f"formation run: the fork server did not start ({exc}); starting each process anew",
                  file=sys.stderr, flush=True)
            return
        meta["fork_server_pid"] = self._forks.pid
        write_json(self.out / "run.json", meta)

    def _child_env(self) -> dict | None:
        """The children's environment: this one, with the directories the scenario's controller
        modules came from on $PYTHONPATH (bridge/scenario/controller_loader.py), so that they import the
        classes this process checked; None (inherit) when there are none."""
        roots = child_python_path(self.s.controllers)
        if not roots:
            return None
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(roots + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
        return env

    def _await_line(self, child: Child, prefix: str, timeout_s: float) -> str:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                line = child.lines.get(timeout=0.1)
                if line.startswith(prefix):
                    return line
            except queue.Empty:
                pass
            if child.proc.poll() is not None:
                raise LaunchError(f"{child.name} exited with code {child.proc.returncode} before {prefix}:\n{child.tail()}")
            if time.monotonic() > deadline:
                raise LaunchError(f"{child.name} did not report {prefix} within {timeout_s:g} s:\n{child.tail()}")

    def start(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        stale = clear_earlier_run(self.out)
        if stale:
            print(f"formation run: removed {len(stale)} files of an earlier run in {self.out} "
                  f"({', '.join(stale[:3])}{', ...' if len(stale) > 3 else ''})", file=sys.stderr, flush=True)
        s = self.s
        labels = list(s.labels) if self.vehicles is None else list(self.vehicles)
        vehicles = [l for l in labels if not (l == 0 and s.leader_kind == "virtual")]
        base = self.port_base
        gcs_local = None if self.gcs is None else ("default" if self.gcs == "default" else self._local_gcs_port())
        try:  # the port plan, checked before anything starts (bridge/swarm/ports.py)
            check_port_plan(vehicles, base, gcs_local)
        except PortPlanError as exc:
            raise LaunchError(f"port plan: {exc}") from None
        free_offboard = {}
        if base == 0:  # every free port picked at once, so that no two are the same
            gcs, *ports = free_udp_ports(len(vehicles) + 1)
            free_offboard = dict(zip(vehicles, ports))
        else:
            gcs = gcs_port(base)
            try:
                check_udp_ports_free({port: f"vehicle {k} {what}" for k in vehicles
                                      for port, what in PortPlan.for_vehicle(k, base).bound_ports().items()})
            except PortInUse as exc:
                raise LaunchError(str(exc)) from None
        self.gcs_port = None if self.gcs is None else gcs
        gcs_arg = "off" if self.gcs is None else (self.gcs if self.gcs != "default" else f"127.0.0.1:{gcs}")
        mode = "--lockstep" if self.lockstep else "--realtime"
        meta = {"scenario": self.ref, "overrides": self.overrides, "mode": "lockstep" if self.lockstep else "realtime",
                "labels": labels, "gcs": gcs_arg, "started_unix_s": time.time(),
                "swarm_labels": list(s.labels), "signing": sorted(self.signing_keys),
                "faults": [str(f) for f in s.faults]}
        write_json(self.out / "run.json", meta)
        self._start_fork_server(meta)
        offboard_ports = {}
        pending = []
        fault_argv = option_argv({k: v for k, v in self.overrides.items() if k in ("net", "link_net", "partition",
                                                                                    "fault", "outer_rate_hz")})  # the autopilot steps by the outer period
        for k in vehicles:
            argv = ["autopilot", "--scenario", self.ref, "--vehicle", str(k), mode, "--gcs", gcs_arg,
                    "--log-dir", str(self.out), *fault_argv]
            argv += ["--port-base", "0"] if base == 0 else (["--port-base", str(base)] if base else [])
            argv += disturbance_flags(self.overrides)  # the plant, wind and sensors it simulates
            if k in self.signing_keys:
                argv += ["--signing-key", str(self.signing_keys[k])]
            if k in free_offboard:
                argv += ["--offboard-port", str(free_offboard[k])]
            pending.append((k, self._spawn(f"autopilot{k}", argv)))
        for k, child in pending:
            line = self._await_line(child, "READY", self.ready_timeout_s)
            fields = dict(f.split("=", 1) for f in line.split()[1:] if "=" in f)
            offboard_ports[k] = (int(fields["offboard_port"]), int(fields["offboard_local_port"]))
        meta["offboard_ports"] = {str(k): p[0] for k, p in offboard_ports.items()}  # where each agent listens
        write_json(self.out / "run.json", meta)
        mesh = None if self.zenoh_router else peer_mesh_configs(len(labels), self.s.swarm_id, ports=free_tcp_ports(len(labels)))
        if mesh is not None:
            meta["zenoh_listen"] = {str(k): list(mesh[i].listen) for i, k in enumerate(labels)}
            write_json(self.out / "run.json", meta)
        agents = []
        for i, k in enumerate(labels):
            argv = ["agent", "--scenario", self.ref, "--vehicle", str(k), mode, "--out", str(self.out), "--go-stdin",
                    *option_argv(self.overrides)]
            if self.link_timeout_s is not None:
                argv += ["--link-timeout", str(self.link_timeout_s)]
            if k in offboard_ports:
                listen_port, autopilot_port = offboard_ports[k]
                argv += ["--mavlink-port", str(listen_port), "--autopilot", f"127.0.0.1:{autopilot_port}"]
            if k in self.signing_keys:
                argv += ["--signing-key", str(self.signing_keys[k])]
            argv += self.agent_args
            if mesh is None:
                argv += ["--zenoh-router", self.zenoh_router]
            else:
                for ep in mesh[i].listen:
                    argv += ["--zenoh-listen", ep]
                for ep in mesh[i].connect:
                    argv += ["--zenoh-connect", ep]
            self._agent_argv[k] = argv
            agents.append(self._spawn(f"agent{k}", argv))
        for child in agents:
            self._await_line(child, "READY", self.ready_timeout_s)

    def _local_gcs_port(self) -> int | None:
        """The port of a --gcs HOST:PORT on this host (it then shares the port space), else None."""
        host, _, port = self.gcs.rpartition(":")
        return int(port) if host in ("127.0.0.1", "localhost", "") and port.isdigit() else None

    def go(self, delay_s: float = 2.0, epoch: float | None = None) -> float:
        """Send every agent GO with the swarm's t = 0: ``epoch`` (unix s; the same on every host
        of a swarm that spans several), or ``delay_s`` from now."""
        epoch = time.time() + delay_s if epoch is None else epoch
        self.epoch = epoch
        self.cpu_ticks_at_go = cpu_ticks()
        for child in self.agents():
            child.proc.stdin.write(f"GO {epoch!r}\n")
            child.proc.stdin.flush()
        if self.s.faults and not self.lockstep:
            threading.Thread(target=self._realtime_faults, name="faults", daemon=True).start()
        return epoch

    # -- faults ----------------------------------------------------------------------------
    def _record_fault(self, fault, what: str, pid: int | None, at_unix_s: float | None = None, **more) -> None:
        """faults.json: what was done for ``fault`` and when (at_unix_s: when it was done, default
        now), on the wall clock and the swarm's; ``more``: further keys."""
        at = time.time() if at_unix_s is None else at_unix_s
        entry = {"fault": str(fault), "t_s": fault.t_s, "done": what, "wall_unix_s": at, "pid": pid, **more}
        if self.epoch is not None:
            entry["wall_t_s"] = at - self.epoch  # when it happened on the swarm's clock
        with self._lock:
            self.faults_done.append(entry)
        write_json(self.out / "faults.json", self.faults_done)

    def _signal(self, name: str, sig: int) -> int | None:
        child = self._current.get(name)
        if child is None or child.proc.poll() is not None:
            return None
        try:
            os.kill(child.proc.pid, sig)
        except ProcessLookupError:
            return None
        return child.proc.pid

    def _realtime_faults(self) -> None:
        """Real time: each fault at epoch + t with the real signals."""
        for f in sorted(self.s.faults, key=lambda f: f.t_s):
            self._carry_out(f)
        # A restarted agent started with spawn="exec" dies with the thread that started it
        # (PR_SET_PDEATHSIG): this one lives until the swarm is stopped.
        self._stopping.wait()

    def _carry_out_and_stay(self, fault) -> None:
        self._carry_out(fault)
        self._stopping.wait()  # as _realtime_faults: a child it started must outlive it

    def inject(self, fault) -> None:
        """Real time: carry out a fault (sim/faults.py Fault) at its t (now, if that is past), as
        a scheduled one is. Lockstep faults are part of the schedule every agent reads at start
        (deterministic, DESIGN.md "Faults"): give them with the scenario's options instead."""
        if self.lockstep:
            raise LaunchError(f"fault {fault}: in lockstep a fault is part of the schedule every agent reads at "
                              "start; give it as an option of the run (--fault, fault=[...])")
        if self.epoch is None:
            raise LaunchError("inject a fault once the swarm is engaged (after go)")
        threading.Thread(target=self._carry_out_and_stay, args=(fault,), name="fault", daemon=True).start()

    def _carry_out(self, f) -> None:
        """Real time: one fault at epoch + t with the real signal."""
        wait = self.epoch + f.t_s - time.time()
        if wait > 0:
            time.sleep(wait)
        name = f"{f.target}{f.label}"
        if f.verb == "kill":
            child = self._current.get(name)
            if child is not None:
                self._expected_exit.add(child.name)  # that process only: its replacement may not fail unseen
            self._record_fault(f, "SIGKILL", self._signal(name, signal.SIGKILL))
        elif f.verb == "stop":
            pid = self._signal(name, signal.SIGSTOP)
            self._record_fault(f, "SIGSTOP", pid)
            threading.Timer(f.for_s, self._resume, args=(f, name)).start()
        elif f.verb == "restart":
            # --join-step: a restart, whose series and logs go on after the killed process's
            step = int(round(f.t_s * self.s.outer_rate_hz))
            started = time.time()
            child = self._spawn(name, self._agent_argv[f.label] + ["--join-step", str(max(step, 1))])
            try:
                self._await_line(child, "READY", self.ready_timeout_s)
                child.proc.stdin.write(f"GO {self.epoch!r}\n" + self._gate_line())
                child.proc.stdin.flush()
            except (LaunchError, OSError) as exc:
                self._fail(child.name, child.proc.poll(), f"the restart failed: {exc}")
            # Recorded when the process was started; it flies once it is up (imports, its Zenoh
            # session, its link: about a second), which ready_wall_t_s says.
            self._record_fault(f, "started a new process", child.proc.pid, at_unix_s=started,
                               ready_wall_t_s=time.time() - self.epoch)

    def _resume(self, fault, name: str) -> None:
        self._record_fault(fault, "SIGCONT", self._signal(name, signal.SIGCONT))

    def _lockstep_replacement(self, label: int) -> None:
        """Lockstep: agent ``label`` ended itself at its scheduled kill: a replacement process keeps
        its vehicle on the swarm's clock and joins at the restart's step (or never)."""
        dt = 1.0 / self.s.outer_rate_hz
        kill = min((f for f in self.s.faults if f.target == "agent" and f.label == label and f.verb == "kill"
                    and not any(d["fault"] == str(f) for d in self.faults_done)), key=lambda f: f.t_s)
        self._record_fault(kill, "the agent ended itself at its step", None)
        restarts = [f for f in self.s.faults if f.target == "agent" and f.label == label and f.verb == "restart"
                    and f.t_s > kill.t_s]
        join = min(restarts, key=lambda f: f.t_s) if restarts else None
        argv = self._agent_argv[label] + ["--join-step", str(join.step(dt)) if join else "never"]
        child = self._spawn(f"agent{label}", argv)
        try:
            self._await_line(child, "READY", self.ready_timeout_s)
            child.proc.stdin.write(f"GO {self.epoch!r}\n" + self._gate_line())
            child.proc.stdin.flush()
        except (LaunchError, OSError) as exc:
            self._fail(child.name, child.proc.poll(), f"the replacement failed: {exc}")
        if join is not None:
            self._record_fault(join, f"replacement joins at step {join.step(dt)}", child.proc.pid)

    def _lockstep_autopilot_stops(self, step: int) -> None:
        """Lockstep: SIGSTOP/SIGCONT a stopped autopilot once the swarm reaches its step."""
        dt = 1.0 / self.s.outer_rate_hz
        for f in self.s.faults:
            if f.target == "autopilot" and f.verb == "stop" and step >= f.step(dt) and \
                    not any(d["fault"] == str(f) for d in self.faults_done):
                name = f"autopilot{f.label}"
                self._record_fault(f, "SIGSTOP", self._signal(name, signal.SIGSTOP))
                threading.Timer(f.for_s, self._resume, args=(f, name)).start()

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
        if self.stop_on_failure:
            raise LaunchError(f"{name} exited with code {code}:\n{why}")

    def agents(self) -> list[Child]:
        return [c for c in self.children if c.name.startswith("agent")]

    # -- running ---------------------------------------------------------------------------
    def _handle_line(self, child: Child, line: str) -> None:
        """One line of a child's stdout (bridge/cli/agent.py: PROGRESS, DONE, STOPPED, PAUSED, STATE)."""
        if line.startswith("PROGRESS"):
            _, k, n = line.split()
            child.last_progress = (int(k), int(n))
        elif line in ("DONE", "STOPPED"):
            child.done = True
        elif line.startswith("PAUSED "):
            child.paused_at = int(line.split()[1])
        elif line.startswith("STATE "):
            child.state = json.loads(line[len("STATE "):])
            child.state_event.set()
        elif line == "FAILED controller":
            child.controller_failed = True

    def _gate_line(self) -> str:
        """What a newly engaged agent is sent after GO: the gate of the others (``run_until``)."""
        if self.gate_step is None:
            return ""
        return f"UNTIL {self.gate_step}\n"

    def _send(self, child: Child, line: str) -> None:
        try:
            child.proc.stdin.write(line + "\n")
            child.proc.stdin.flush()
        except (OSError, ValueError):  # it has ended; wait() notices
            pass

    def run_until(self, step: int | None, progress=None, poll_s: float = 0.02) -> None:
        """Lockstep, agents started with --control-stdin: let every agent take the steps before
        ``step`` (None: all of them) and wait until each is held there, done, or ended."""
        self.gate_step = step
        for child in self.agents():
            if child.proc.poll() is None:
                self._send(child, f"UNTIL {'end' if step is None else step}")
        self.wait(progress, poll_s, until_step=step)

    def query(self, label: int, timeout_s: float = 10.0) -> dict:
        """The latest state of agent ``label`` (an agent started with --control-stdin): its last
        step, its vehicle's telemetry, its latest message, the neighbours it trusts."""
        child = self._current.get(f"agent{label}")
        if child is None or child.proc.poll() is not None:
            raise LaunchError(f"agent {label} is not running")
        child.state_event.clear()
        self._send(child, "QUERY")
        deadline = time.monotonic() + timeout_s
        while not child.state_event.is_set():
            self._drain(child)
            if child.state_event.is_set():
                break
            if child.proc.poll() is not None or time.monotonic() > deadline:
                raise LaunchError(f"agent {label} did not answer QUERY (exit code {child.proc.poll()})")
            try:
                self._handle_line(child, child.lines.get(timeout=0.05))
            except queue.Empty:
                pass
        return child.state

    def _drain(self, child: Child) -> None:
        while True:
            try:
                line = child.lines.get_nowait()
            except queue.Empty:
                return
            self._handle_line(child, line)

    def poll(self, until_step: int | None = None) -> list[Child]:
        """One look at every child: read their lines, name those that ended (a scheduled kill
        gets its lockstep replacement; a failure is recorded in ``failures``). Returns the agents
        still running (with until_step: and not held before it). Raises LaunchError on a failure
        if the run asked to stop on it, and on a controller's failure (agents/controller.py)
        whatever it asked."""
        for child in list(self.children):
            self._drain(child)
            if child.controller_failed and not child.done:  # it waits, alive, for the run to stop
                child.done = True
                self._fail(child.name, CONTROLLER_EXIT_CODE, child.tail(60), controller=True)
            code = child.proc.poll()
            if code is None or child.exited:
                continue
            child.exited = True
            scheduled = child.name in self._expected_exit or (self.lockstep and code == 137)
            if scheduled:
                child.done = True
                if self.lockstep and child.role.startswith("agent"):
                    self._lockstep_replacement(int(child.role[len("agent"):]))
            elif child.role.startswith("agent") and code == 0:
                child.done = True
            elif child.role.startswith("agent") and code == CONTROLLER_EXIT_CODE:
                child.done = True
                self._fail(child.name, code, child.tail(60), controller=True)
            elif not child.done or child.role.startswith("autopilot"):
                child.done = True
                self._fail(child.name, code, child.tail())
        live = [c for c in self.agents() if not c.done]
        if until_step is not None:
            live = [c for c in live if c.paused_at != until_step]
        return live

    def wait(self, progress=None, poll_s: float = 0.1, until_step: int | None = None) -> None:
        """Until every agent is done (printed DONE, or ended: as scheduled, or failing), or, with
        until_step, held before that step (``run_until``). Raises as ``poll`` does."""
        while True:
            live = self.poll(until_step)
            if not live:
                return
            k = min(c.last_progress[0] for c in live)
            if self.lockstep:
                self._lockstep_autopilot_stops(k)
            if progress is not None:
                progress(k, max(c.last_progress[1] for c in self.agents()))
            time.sleep(poll_s)

    # -- stopping --------------------------------------------------------------------------
    def stop(self, grace_s: float = 5.0) -> None:
        self._stopping.set()
        for group in (self.agents(), [c for c in self.children if not c.name.startswith("agent")]):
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
        if self._forks is not None:
            self._forks.close()

    def pids(self) -> list[int]:
        return [c.proc.pid for c in self.children]

    def processes_left(self) -> int:
        """Children still alive (after ``stop`` this must be 0)."""
        return sum(c.proc.poll() is None for c in self.children)
