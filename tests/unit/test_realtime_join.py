"""The real-time loop (bridge/nodes/realtime_loop.py) of an agent that joins a flying swarm, run
on a simulated clock against a replayed autopilot: which steps it takes, how it stamps them and
which it publishes. No process, no socket: the autopilot's deliveries are scripted, and the loop's
clock moves only when it waits for them or ends a turn, so each run is the same.

The autopilot is modelled as the real one behaves: out of OFFBOARD it streams its state at 50 Hz,
each sent STREAM_AGE_S after the state's outer boundary; in OFFBOARD it pushes every state at its
boundary. Deliveries take DELIVERY_S. A joiner takes its vehicle over out of OFFBOARD (its failsafe
fired) and selects OFFBOARD at its first step."""
from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

import bridge.nodes.realtime_loop as realtime_loop
from bridge.mavlink.offboard_telemetry import Telemetry
from bridge.nodes.agent import StampClock
from bridge.nodes.agent_options import AgentOptions
from bridge.nodes.realtime_loop import RealtimeLoop, runs_ahead

DT_S = 0.004  # the paper's outer step
EPOCH_UNIX_S = 1.0e9  # the swarm's t = 0 on the simulated wall clock
# The autopilot's clock minus the swarm's: it booted some 3 s before t = 0, its outer boundaries
# 0.9 ms off the swarm's step grid (a phase at which the stamp clock's fall after a late first
# read takes the index more than a step ahead).
AP_CLOCK_S = 3.0009
STREAM_EVERY = 5  # out of OFFBOARD, one state in 5 is streamed (50 Hz at 250 Hz)
STREAM_AGE_S = 0.0022  # a streamed state is sent this long after its boundary
DELIVERY_S = 0.0002  # a datagram's trip
OFFBOARD_AFTER_S = 0.005  # the vehicle is in OFFBOARD this long after the joiner's first step
# How long the new process's loop turns take (from reading a state to waiting for the next):
# the first ones slow while its caches are cold, each a little under a period after the first,
# so that it catches up on the pushes without skipping one; then WARM_TURN_S each.
COLD_TURNS_S = (0.013, 0.0032, 0.0032, 0.0032, 0.0032, 0.0032)
WARM_TURN_S = 0.0005
JOIN_AT_S = 9.0  # swarm time at which the new process is up
LOADED_EXTRA_S = 0.009  # on a loaded host, how much longer a delivery takes
LOADED_FOR_S = 0.3  # how long after the joiner's first step the host stays loaded
RUN_S = 1.5  # how long it flies in the test [s of swarm time]


class SimClock:
    """The ``time`` the loop reads: moves only when the loop waits or computes."""

    def __init__(self, swarm_t_s: float) -> None:
        self.now_s = swarm_t_s  # swarm time

    def monotonic(self) -> float:
        return self.now_s

    def time(self) -> float:
        return EPOCH_UNIX_S + self.now_s

    def sleep(self, s: float) -> None:
        self.now_s += max(s, 0.0)


class ReplayedAutopilot:
    """The agent's end of the offboard link, delivering the states the autopilot sends (module
    docstring). ``slower_s``: deliveries take that much longer until ``faster_from_s`` (a loaded
    host), then less and less over ``faster_over_s`` (less than a period a push: no burst), so
    that the fastest delivery is seen only while the agent flies."""

    def __init__(self, clock: SimClock, slower_s: float = 0.0, faster_from_s: float = math.inf,
                 faster_over_s: float = 0.1) -> None:
        self.clock = clock
        self.offboard_from_s = math.inf  # swarm time from which the vehicle is in OFFBOARD
        self.slower_s, self.faster_from_s, self.faster_over_s = slower_s, faster_from_s, faster_over_s
        self.j = int(math.ceil((clock.now_s + AP_CLOCK_S) / DT_S))  # the next boundary not yet sent
        self.telemetry: Telemetry | None = None

    def _boundary_s(self, j: int) -> float:
        return j * DT_S - AP_CLOCK_S

    def _next(self) -> tuple[float, int]:
        """(arrival [swarm s], boundary index) of the next state sent."""
        j = self.j
        while self._boundary_s(j) < self.offboard_from_s and j % STREAM_EVERY:
            j += 1
        sent = self._boundary_s(j) + (0.0 if self._boundary_s(j) >= self.offboard_from_s else STREAM_AGE_S)
        slower = min(max(1.0 - (sent - self.faster_from_s) / self.faster_over_s, 0.0), 1.0)
        trip = DELIVERY_S + slower * self.slower_s
        return sent + trip, j

    def _deliver(self, j: int) -> object:
        self.j = j + 1
        self.telemetry = Telemetry(4 * j, (0.0, 0.0, 5.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
        return self.telemetry

    def poll(self, timeout_s: float) -> object | None:
        arrival, j = self._next()
        if arrival > self.clock.now_s + max(timeout_s, 0.0):
            self.clock.sleep(timeout_s)
            return None
        self.clock.now_s = max(self.clock.now_s, arrival)
        return self._deliver(j)

    def drain(self) -> int:
        n = 0
        while self.poll(0.0) is not None:
            n += 1
        return n

    def wait_telemetry(self, time_boot_ms, timeout_s: float) -> Telemetry:
        self.poll(timeout_s)
        return self.telemetry

    def stop_unread_streams(self) -> None:
        pass

    def request_state_nowait(self) -> None:
        pass


class JoiningAgent:
    """What the loop uses of bridge/nodes/agent.py's Agent: a follower with no neighbour heard,
    its steps, setpoints and messages recorded."""

    def __init__(self, clock: SimClock, link: ReplayedAutopilot) -> None:
        self.label, self.neighbours, self.dt = 2, [1, 3], DT_S
        self.opt = AgentOptions(lockstep=False, duration_s=JOIN_AT_S + RUN_S, epoch_unix_s=EPOCH_UNIX_S,
                                join_step=int(JOIN_AT_S / DT_S))
        self.link, self.clock, self.step, self.now_s = link, StampClock(), -1, 0.0
        self.n_steps = int(round(self.opt.duration_s / DT_S))
        self._sim = clock
        self.steps: list[tuple[int, float]] = []  # (k, t) of every step taken
        self.stamps_ms: list[int] = []  # the autopilot's stamp of each step's state
        self.published: list[tuple[int, float]] = []
        self.setpoints = 0
        self.feed = SimpleNamespace(latest=lambda j: None, listen=lambda s: clock.sleep(s))
        self.engagement = SimpleNamespace(watch_mode=self._watch_mode)
        self.logs = SimpleNamespace(row=self._row)

    def _row(self, k, t, p, v, att, out, time_boot_ms) -> None:
        self.steps.append((k, t))
        self.stamps_ms.append(time_boot_ms)

    def _watch_mode(self, t_s: float, joined_now: bool) -> None:
        if joined_now:  # it selects OFFBOARD, which the vehicle enters shortly after
            self.link.offboard_from_s = self._sim.now_s + OFFBOARD_AFTER_S

    def trusted(self, t, newest) -> dict:
        return {}

    def join_estimate(self, t, inbox) -> None:
        pass

    def compute(self, k, t, tel, inbox):
        return SimpleNamespace(message=(k, t))

    def progress(self, k, n_steps) -> None:
        """Called at the end of each turn: the turn's time passes."""
        n = len(self.steps) - 1
        self._sim.sleep(COLD_TURNS_S[n] if n < len(COLD_TURNS_S) else WARM_TURN_S)

    def setpoint(self, t_ms, out) -> None:
        self.setpoints += 1

    def publish(self, msg) -> None:
        self.published.append(msg)


def fly_joiner(monkeypatch, **autopilot) -> JoiningAgent:
    clock = SimClock(JOIN_AT_S)
    monkeypatch.setattr(realtime_loop, "time", clock)
    agent = JoiningAgent(clock, ReplayedAutopilot(clock, **autopilot))
    RealtimeLoop(agent).run(agent.progress)
    return agent


def assert_heard_throughout(agent: JoiningAgent) -> None:
    """Every step is within a step of its state time (what every receiver checks), and each is
    published: the joiner is heard from its first step to the end."""
    assert len(agent.steps) > 0.9 * (RUN_S - realtime_loop.JOIN_LISTEN_S) / DT_S
    off = [(k, round((t - k * DT_S) * 1e3, 2)) for k, t in agent.steps if abs(t - k * DT_S) > DT_S]
    assert not off, f"steps more than a step off their state time (k, ms): {off[:5]}"
    assert agent.published == agent.steps
    assert [k for k, _ in agent.steps] == sorted({k for k, _ in agent.steps})


def test_a_joiner_learns_its_autopilots_clock_before_its_first_step_and_is_heard_throughout(monkeypatch):
    """Its states stream (20 ms apart) until it selects OFFBOARD, and its first turns are slow.
    Stepping at once, it would take its first state's time from a late read of it (the offset
    10 ms too large); the pushes would then move its clock back, its index would run more than a
    step ahead of every later state, and not one more of its messages would be published."""
    agent = fly_joiner(monkeypatch)
    assert_heard_throughout(agent)
    first_t = agent.steps[0][1]
    state_s = agent.stamps_ms[0] / 1000.0 - AP_CLOCK_S  # when its state was sampled, on the swarm clock
    assert first_t - state_s == pytest.approx(STREAM_AGE_S + DELIVERY_S, abs=1e-4)  # the stream's fastest delivery
    assert first_t >= JOIN_AT_S + realtime_loop.JOIN_LISTEN_S


def test_a_faster_delivery_after_the_first_steps_costs_a_step_not_the_rest_of_the_run(monkeypatch):
    """Deliveries are LOADED_EXTRA_S slower (a loaded host) until LOADED_FOR_S after the joiner's
    first step, then fast within 0.1 s, a little faster each push: the stamp clock moves back by more than two
    steps while the joiner flies, with no push skipped. The states whose index is taken are not
    stepped on (their setpoint is the last again), and every step stays heard."""
    agent = fly_joiner(monkeypatch, slower_s=LOADED_EXTRA_S,
                       faster_from_s=JOIN_AT_S + realtime_loop.JOIN_LISTEN_S + LOADED_FOR_S)
    assert_heard_throughout(agent)
    assert agent.setpoints > len(agent.steps)  # the skipped states' setpoints: the last again


def test_a_state_whose_next_index_is_more_than_a_step_ahead_is_not_stepped_on():
    assert not runs_ahead(1.0, DT_S, 249)  # the next index, 250, is its state's
    assert not runs_ahead(1.0 - 0.9 * DT_S, DT_S, 249)  # less than a step early: within the receivers' check
    assert runs_ahead(1.0 - 1.1 * DT_S, DT_S, 249)
    assert not runs_ahead(-0.001, DT_S, -1)
