"""Scheduled faults (docs/design/faults-network.md): what a run does to its own processes, and when.

A fault is "t=6 kill agent 2", "t=6 kill autopilot 3", "t=6 stop agent 2 for 1.5 s" (hung, not
dead: SIGSTOP then SIGCONT in real time) or "t=8 restart agent 2" (after a kill). The launcher
carries them out (bridge/swarm/launcher.py): in real time with the real signals at the wall time of
t; in lockstep at a step boundary, so that the run is deterministic: a killed process ends
abruptly once it reaches the step of t, a stopped agent stays silent (no estimates, no
setpoints) for the steps of FOR_S while the swarm's clock goes on, and a restarted agent joins
at the step of its restart.

``absent_steps`` is what lockstep needs to be deterministic: the steps at which an agent sends
nothing, so that its neighbours' buses know not to wait for them.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass

VERBS = ("kill", "stop", "restart")
TARGETS = ("agent", "autopilot")
_FAULT = re.compile(r"^\s*t\s*=\s*(?P<t>[-+0-9.eE]+)\s+(?P<verb>kill|stop|restart)\s+"
                    r"(?:(?P<for1>[-+0-9.eE]+)\s*s?\s+)?(?P<target>agent|autopilot)\s+(?P<label>\d+)"
                    r"(?:\s+for\s+(?P<for2>[-+0-9.eE]+)\s*s?)?\s*$")
NEVER = 2 ** 62  # a step no run reaches


class FaultError(ValueError):
    """A fault is malformed or does not fit the scenario; the message names it."""


@dataclass(frozen=True)
class Fault:
    t_s: float
    verb: str  # kill | stop | restart
    target: str  # agent | autopilot
    label: int
    for_s: float = 0.0  # stop only: how long

    def __post_init__(self) -> None:
        if self.verb not in VERBS:
            raise FaultError(f"fault verb must be one of {VERBS}, got {self.verb!r}")
        if self.target not in TARGETS:
            raise FaultError(f"fault target must be one of {TARGETS}, got {self.target!r}")
        if not (math.isfinite(self.t_s) and self.t_s >= 0.0):
            raise FaultError(f"fault time must be >= 0, got {self.t_s}")
        if isinstance(self.label, bool) or not isinstance(self.label, int) or self.label < 0:
            raise FaultError(f"fault label must be a vehicle label, got {self.label!r}")
        if self.verb == "stop" and not (math.isfinite(self.for_s) and self.for_s > 0.0):
            raise FaultError(f"'stop' needs a positive duration (stop FOR_S), got {self.for_s}")
        if self.verb != "stop" and self.for_s != 0.0:
            raise FaultError(f"only 'stop' takes a duration, not {self.verb!r}")
        if self.verb == "restart" and self.target == "autopilot":
            raise FaultError("restarting an autopilot is not supported: a rebooted vehicle starts a new "
                             "clock (time_boot_ms from 0) that the swarm's lockstep cannot take back")

    @classmethod
    def parse(cls, text: str) -> "Fault":
        """'t=6 kill agent 2', 't=6 stop agent 2 for 1.5 s' (or 't=6 stop 1.5 agent 2'), 't=8 restart agent 2'."""
        m = _FAULT.match(text)
        if m is None:
            raise FaultError(f"bad fault {text!r}: want 't=T kill|restart agent|autopilot K' or "
                             "'t=T stop agent|autopilot K for S'")
        dur = m.group("for1") or m.group("for2")
        try:
            return cls(float(m.group("t")), m.group("verb"), m.group("target"), int(m.group("label")),
                       float(dur) if dur else 0.0)
        except FaultError as exc:
            raise FaultError(f"bad fault {text!r}: {exc}") from None

    def __str__(self) -> str:
        extra = f" for {self.for_s:g} s" if self.verb == "stop" else ""
        return f"t={self.t_s:g} {self.verb} {self.target} {self.label}{extra}"

    def step(self, dt_s: float) -> int:
        """The outer step at which it takes effect (lockstep)."""
        return int(round(self.t_s / dt_s))


def check_schedule(faults, labels, vehicles) -> None:
    """Raise FaultError unless every fault names an existing process, and every restart follows a
    kill of the same agent (and nothing happens to it while it is dead)."""
    dead: dict[int, float] = {}
    for f in sorted(faults, key=lambda f: f.t_s):
        if f.label not in labels:
            raise FaultError(f"fault '{f}': no vehicle {f.label} (labels {sorted(labels)})")
        if f.target == "autopilot" and f.label not in vehicles:
            raise FaultError(f"fault '{f}': vehicle {f.label} has no autopilot (a virtual leader)")
        key = (f.target, f.label)
        if f.verb == "restart":
            if key not in dead:
                raise FaultError(f"fault '{f}': restart without an earlier kill of {f.target} {f.label}")
            del dead[key]
        elif key in dead:
            raise FaultError(f"fault '{f}': {f.target} {f.label} was killed at t={dead[key]:g} s")
        elif f.verb == "kill":
            dead[key] = f.t_s


def absent_steps(faults, label: int, dt_s: float) -> list[tuple[int, int]]:
    """The [first, end) step windows in which agent ``label`` publishes nothing (lockstep): from
    a kill to its restart (or to the end), and while it is stopped."""
    windows = []
    killed_at = None
    for f in sorted((f for f in faults if f.target == "agent" and f.label == label), key=lambda f: f.t_s):
        if f.verb == "kill":
            killed_at = f.step(dt_s)
        elif f.verb == "restart" and killed_at is not None:
            windows.append((killed_at, f.step(dt_s)))
            killed_at = None
        elif f.verb == "stop":
            windows.append((f.step(dt_s), f.step(dt_s) + max(int(round(f.for_s / dt_s)), 1)))
    if killed_at is not None:
        windows.append((killed_at, NEVER))
    return windows


def rejoins(faults, label: int, dt_s: float) -> list[tuple[int, int]]:
    """(join step, process number) of each restart of agent ``label`` (lockstep): the first
    process is 1, and each kill starts the next one (a replacement, which keeps the vehicle's
    clock until it joins at its restart's step, or never)."""
    out = []
    process = 1
    killed = False
    for f in sorted((f for f in faults if f.target == "agent" and f.label == label), key=lambda f: f.t_s):
        if f.verb == "kill" and not killed:
            process += 1
            killed = True
        elif f.verb == "restart" and killed:
            out.append((f.step(dt_s), process))
            killed = False
    return out


def is_absent(windows, step: int) -> bool:
    return any(a <= step < b for a, b in windows)
