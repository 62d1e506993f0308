"""What a scenario says about one agent, in outer steps: whose messages its bus takes, when the
fault schedule has it (or another agent) silent, and where a replacement joins.

Pure functions of the scenario (no process, no bus): the agent (bridge/nodes/agent.py), its bus
(bridge/cli/agent.py builds it with these) and the tests read the same schedule.
See docs/design/faults-network.md.
"""
from __future__ import annotations

from dataclasses import dataclass

from sim.faults import NEVER, absent_steps, rejoins
from sim.network import rejoin_steps
from sim.scenario import Scenario


def leader_children(scenario: Scenario) -> list[int]:
    """The followers that read the leader (label 0) directly: its out-edges in the graph."""
    return sorted(i for (j, i) in scenario.graph.edges if j == 0)


def bus_neighbours(scenario: Scenario, label: int, lockstep: bool) -> list[int]:
    """Whose messages an agent's bus takes: a follower's graph neighbours; the leader's children
    (in lockstep it paces on them; in real time it reads the router's clock off their messages)."""
    if label == 0:
        return leader_children(scenario)
    return sorted(scenario.graph.neighbours(label))


def absent_windows(scenario: Scenario, labels) -> dict[int, list[tuple[int, int]]]:
    """Per label, the lockstep steps in which that agent is scheduled to send nothing."""
    dt = 1.0 / scenario.outer_rate_hz
    return {j: absent_steps(scenario.faults, j, dt) for j in labels}


def rejoin_holds(scenario: Scenario, label: int) -> list[tuple[int, int, int]]:
    """Lockstep: (step, reader, process) for the bus of agent ``label``: before publishing that
    step it waits for the replacement of an agent that reads it, which joins soon after
    (``sim.network.rejoin_steps``), so that the replacement hears every step its join uses."""
    dt = 1.0 / scenario.outer_rate_hz
    holds = []
    for reader in scenario.labels:
        if reader == label or label not in bus_neighbours(scenario, reader, True):
            continue
        for join, process in rejoins(scenario.faults, reader, dt):
            _, first = rejoin_steps(scenario.network, reader, bus_neighbours(scenario, reader, True), dt, join)
            holds.append((first, reader, process))
    return holds


@dataclass(frozen=True)
class OwnFaults:
    """This agent process's own scheduled faults, in lockstep steps (real time: none; the
    launcher carries them out on the clock)."""

    exit_step: int | None  # a scheduled kill ends the process at this step (None: none)
    silent_windows: tuple[tuple[int, int], ...]  # [first, end) steps of a stop: no message, no setpoint

    def silent(self, k: int) -> bool:
        """Whether step k falls in a stop."""
        return any(a <= k < b for a, b in self.silent_windows)

    def resumes(self, k: int) -> bool:
        """Whether step k is the first after a stop."""
        return any(b == k for _, b in self.silent_windows)


def own_faults(scenario: Scenario, label: int, join_step: int, lockstep: bool) -> OwnFaults:
    """The faults of agent ``label`` that fall to the process started at ``join_step`` (0: the
    first process; a replacement sees only those from its join on)."""
    if not lockstep:
        return OwnFaults(None, ())
    dt = 1.0 / scenario.outer_rate_hz
    own = [f for f in scenario.faults if f.target == "agent" and f.label == label]
    kills = [f.step(dt) for f in own if f.verb == "kill" and f.step(dt) >= max(join_step, 1)]
    windows = tuple((a, b) for a, b in absent_steps(own, label, dt) if a >= join_step and b < NEVER)
    return OwnFaults(min(kills) if kills else None, windows)
