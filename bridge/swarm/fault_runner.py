"""Scheduled faults (sim/faults.py) carried out on the swarm's processes, and recorded in
``faults.json`` with their sim and wall times (docs/design/faults-network.md).

Real time: the real signals at the wall time of t (SIGKILL; SIGSTOP then SIGCONT; a new agent
process for a restart). Lockstep (deterministic): a killed agent or autopilot ends itself at its
step, a stopped agent stays silent on its own; a killed agent's vehicle is kept on the swarm's
clock by a replacement agent process, started at once, which joins at the restart's step (or
never); a stopped autopilot gets SIGSTOP/SIGCONT when the swarm reaches its step (its agent
waits: the result does not change).
"""
from __future__ import annotations

import signal
import threading
import time

from bridge.runs.json_file import write_json


class FaultRunner:
    """Carries out the faults of one swarm and writes faults.json. ``swarm``: the supervisor
    (bridge/swarm/launcher.py Swarm): its scenario, epoch, current processes, signal, restart_agent."""

    def __init__(self, swarm) -> None:
        self.swarm = swarm
        self.done: list[dict] = []  # what faults.json records
        self._lock = threading.Lock()

    @property
    def dt_s(self) -> float:
        return 1.0 / self.swarm.s.outer_rate_hz

    def record(self, fault, what: str, pid: int | None, at_unix_s: float | None = None, **more) -> None:
        """faults.json: what was done for ``fault`` and when (at_unix_s: when it was done, default
        now), on the wall clock and the swarm's; ``more``: further keys."""
        at = time.time() if at_unix_s is None else at_unix_s
        entry = {"fault": str(fault), "t_s": fault.t_s, "done": what, "wall_unix_s": at, "pid": pid, **more}
        if self.swarm.epoch is not None:
            entry["wall_t_s"] = at - self.swarm.epoch  # when it happened on the swarm's clock
        with self._lock:
            self.done.append(entry)
            write_json(self.swarm.out / "faults.json", self.done)

    def _was_done(self, fault) -> bool:
        return any(d["fault"] == str(fault) for d in self.done)

    # -- real time -------------------------------------------------------------------------
    def start_realtime(self) -> None:
        """Real time: a thread that carries out each scheduled fault at epoch + t."""
        threading.Thread(target=self._realtime, name="faults", daemon=True).start()

    def _realtime(self) -> None:
        for f in sorted(self.swarm.s.faults, key=lambda f: f.t_s):
            self.carry_out(f)
        # A restarted agent started with spawn="exec" dies with the thread that started it
        # (PR_SET_PDEATHSIG): this one lives until the swarm is stopped.
        self.swarm.stopping.wait()

    def inject(self, fault) -> None:
        """Real time: carry out one fault at its t (now, if that is past), in a thread of its own."""
        threading.Thread(target=self._carry_out_and_stay, args=(fault,), name="fault", daemon=True).start()

    def _carry_out_and_stay(self, fault) -> None:
        self.carry_out(fault)
        self.swarm.stopping.wait()  # as _realtime: a child it started must outlive it

    def carry_out(self, f) -> None:
        """Real time: one fault at epoch + t with the real signal."""
        wait = self.swarm.epoch + f.t_s - time.time()
        if wait > 0:
            time.sleep(wait)
        name = f"{f.target}{f.label}"
        if f.verb == "kill":
            child = self.swarm.current.get(name)
            if child is not None:
                self.swarm.expected_exit.add(child.name)  # that process only: its replacement may not fail unseen
            self.record(f, "SIGKILL", self.swarm.signal(name, signal.SIGKILL))
        elif f.verb == "stop":
            self.record(f, "SIGSTOP", self.swarm.signal(name, signal.SIGSTOP))
            threading.Timer(f.for_s, self._resume, args=(f, name)).start()
        elif f.verb == "restart":
            # join_step: a restart, whose series and logs go on after the killed process's
            step = int(round(f.t_s * self.swarm.s.outer_rate_hz))
            started = time.time()
            child = self.swarm.restart_agent(f.label, max(step, 1), "the restart failed")
            # Recorded when the process was started; it flies once it is up (imports, its Zenoh
            # session, its link: about a second), which ready_wall_t_s says.
            self.record(f, "started a new process", child.proc.pid, at_unix_s=started,
                        ready_wall_t_s=time.time() - self.swarm.epoch)

    def _resume(self, fault, name: str) -> None:
        self.record(fault, "SIGCONT", self.swarm.signal(name, signal.SIGCONT))

    # -- lockstep --------------------------------------------------------------------------
    def lockstep_replacement(self, label: int) -> None:
        """Lockstep: agent ``label`` ended itself at its scheduled kill: a replacement process keeps
        its vehicle on the swarm's clock and joins at the restart's step (or never)."""
        faults = self.swarm.s.faults
        kill = min((f for f in faults if f.target == "agent" and f.label == label and f.verb == "kill"
                    and not self._was_done(f)), key=lambda f: f.t_s)
        self.record(kill, "the agent ended itself at its step", None)
        restarts = [f for f in faults if f.target == "agent" and f.label == label and f.verb == "restart"
                    and f.t_s > kill.t_s]
        join = min(restarts, key=lambda f: f.t_s) if restarts else None
        child = self.swarm.restart_agent(label, join.step(self.dt_s) if join else None, "the replacement failed")
        if join is not None:
            self.record(join, f"replacement joins at step {join.step(self.dt_s)}", child.proc.pid)

    def lockstep_autopilot_stops(self, step: int) -> None:
        """Lockstep: SIGSTOP/SIGCONT a stopped autopilot once the swarm reaches its step."""
        for f in self.swarm.s.faults:
            if f.target == "autopilot" and f.verb == "stop" and step >= f.step(self.dt_s) and not self._was_done(f):
                name = f"autopilot{f.label}"
                self.record(f, "SIGSTOP", self.swarm.signal(name, signal.SIGSTOP))
                threading.Timer(f.for_s, self._resume, args=(f, name)).start()
