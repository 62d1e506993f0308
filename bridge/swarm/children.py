"""The launcher's children as processes: starting one from its ChildSpec (bridge/swarm/plan.py),
reading what it says (the line protocol of bridge/nodes/protocol.py), and run.json, the record
of the run that only this module writes.

A child is started from the fork server (bridge/swarm/fork_server.py) or as a new interpreter,
with its configuration document in the run directory (``<name>.config.json``) and its log there
(``<name>.stderr``; a restart of the same vehicle's process: ``<name>-<n>.*``). A thread reads
its stdout into a queue; ``handle_line`` keeps what the lines say on the ``Child``.
"""
from __future__ import annotations

import json
import os
import queue
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from bridge.nodes.config import write_document
from bridge.nodes.protocol import FAILED_CONTROLLER, Said
from bridge.runs.json_file import write_json
from bridge.scenario.controller_loader import child_python_path
from bridge.swarm.fork_server import ForkedProcess, ForkServer, ForkServerError, die_with_parent
from bridge.swarm.plan import ChildSpec

LINE_POLL_S = 0.1  # how often a wait for a line looks whether the child ended
STDERR_TAIL_LINES = 8  # of a failed child's log, in its failure


class LaunchError(RuntimeError):
    """The swarm could not start or a child failed; the message names it and why."""


@dataclass
class Child:
    name: str  # "autopilot1", "agent0", "agent2-1" (the second process of agent 2)
    proc: subprocess.Popen | ForkedProcess
    stderr_path: Path
    spec: ChildSpec
    lines: "queue.Queue[str]" = field(default_factory=queue.Queue)
    done: bool = False
    last_progress: tuple[int, int] = (0, 1)
    exited: bool = False
    paused_at: int | None = None  # lockstep, control_stdin: the step it is held before (PAUSED)
    controller_failed: bool = False  # it said FAILED controller
    state: dict | None = None  # its latest answer to QUERY (STATE)
    state_event: threading.Event = field(default_factory=threading.Event)

    @property
    def role(self) -> str:
        """``agent2``: every process of that vehicle's agent (a restart is a new one)."""
        return self.spec.name

    @property
    def is_agent(self) -> bool:
        return self.spec.role == "agent"

    def tail(self, n: int = STDERR_TAIL_LINES) -> str:
        try:
            return "\n".join(self.stderr_path.read_text().splitlines()[-n:])
        except OSError:
            return ""


def handle_line(child: Child, line: str) -> None:
    """Keep on ``child`` what one of its stdout lines says (PROGRESS, DONE, STOPPED, PAUSED, STATE, FAILED)."""
    word, _, rest = line.partition(" ")
    if word == Said.PROGRESS.value:
        k, n = rest.split()
        child.last_progress = (int(k), int(n))
    elif line in (Said.DONE.value, Said.STOPPED.value):
        child.done = True
    elif word == Said.PAUSED.value and rest:
        child.paused_at = int(rest.split()[0])
    elif word == Said.STATE.value and rest:
        child.state = json.loads(rest)
        child.state_event.set()
    elif line == FAILED_CONTROLLER:
        child.controller_failed = True


def drain(child: Child) -> None:
    """Handle every line the child has said so far."""
    while True:
        try:
            line = child.lines.get_nowait()
        except queue.Empty:
            return
        handle_line(child, line)


def send(child: Child, line: str) -> None:
    """One order on the child's stdin; a child that has ended is left to poll to notice."""
    try:
        child.proc.stdin.write(line + "\n")
        child.proc.stdin.flush()
    except (OSError, ValueError):
        pass


def await_line(child: Child, word: Said, timeout_s: float) -> str:
    """The first line that starts with ``word`` (earlier lines are dropped); LaunchError naming the
    child if it ends or stays silent that long."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            line = child.lines.get(timeout=LINE_POLL_S)
            if line.startswith(word.value):
                return line
        except queue.Empty:
            pass
        if child.proc.poll() is not None:
            raise LaunchError(f"{child.name} exited with code {child.proc.returncode} before {word.value}:\n{child.tail()}")
        if time.monotonic() > deadline:
            raise LaunchError(f"{child.name} did not report {word.value} within {timeout_s:g} s:\n{child.tail()}")


def _read_stdout(child: Child) -> None:
    for line in child.proc.stdout:
        child.lines.put(line.rstrip("\n"))


class RunJson:
    """run.json: the run's record, written whole each time a key changes (bridge/runs/run_dir.py reads it)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.meta: dict = {}

    def update(self, **keys) -> None:
        self.meta.update(keys)
        write_json(self.path, self.meta)

    @property
    def written(self) -> bool:
        return bool(self.meta)


class Starter:
    """Starts children: forks of one fork server (spawn="fork"), or new interpreters."""

    def __init__(self, out_dir: Path, scenario, python: str, spawn: str, ready_timeout_s: float) -> None:
        self.out = out_dir
        self.python = python
        self.spawn_mode = spawn
        self.ready_timeout_s = ready_timeout_s
        self.env = child_env(scenario)
        self.scenario = scenario
        self.forks: ForkServer | None = None

    def start_fork_server(self) -> int | None:
        """spawn="fork": the server every child is forked from; its PID. If it does not start,
        the children are new interpreters, as with spawn="exec" (said on stderr)."""
        if self.spawn_mode != "fork" or self.forks is not None:
            return None
        try:
            self.forks = ForkServer(self.python, self.scenario, self.out / "fork_server.stderr", env=self.env,
                                    ready_timeout_s=self.ready_timeout_s)
        except (ForkServerError, OSError) as exc:
            print(f"formation run: the fork server did not start ({exc}); starting each process anew",
                  file=sys.stderr, flush=True)
            return None
        return self.forks.pid

    def start(self, spec: ChildSpec, n: int) -> Child:
        """Start ``spec``'s process, the ``n``-th of its name (0: the first)."""
        name = spec.name if n == 0 else f"{spec.name}-{n}"
        err = self.out / f"{name}.stderr"
        argv = spec.argv(write_document(spec.config, self.out / f"{name}.config.json"))
        with open(err, "w") as stderr:
            if self.forks is not None:
                try:
                    proc = self.forks.spawn(argv, stderr)
                except ForkServerError as exc:
                    raise LaunchError(f"{name}: {exc}") from None
            else:
                proc = subprocess.Popen([self.python, "-m", "bridge.cli", *argv], stdin=subprocess.PIPE,
                                        stdout=subprocess.PIPE, stderr=stderr, text=True, bufsize=1,
                                        preexec_fn=die_with_parent, cwd=os.getcwd(), env=self.env)
        child = Child(name, proc, err, spec)
        threading.Thread(target=_read_stdout, args=(child,), daemon=True).start()
        return child

    def close(self) -> None:
        if self.forks is not None:
            self.forks.close()


def child_env(scenario) -> dict | None:
    """The children's environment: this one, with the directories the scenario's controller
    modules came from on $PYTHONPATH (bridge/scenario/controller_loader.py), so that they import the
    classes this process checked; None (inherit) when there are none."""
    roots = child_python_path(scenario.controllers)
    if not roots:
        return None
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(roots + [p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p])
    return env
