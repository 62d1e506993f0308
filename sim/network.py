"""The emulated network between agents (docs/design/faults-network.md): what happens
to each message on each directed edge, as a deterministic function of a seed, the edge and the
message's step.

A channel (one edge j -> i) can lose a message (independently, or in bursts: a two-state
Gilbert-Elliott chain), delay it (a fixed delay plus uniform jitter), duplicate it, and hold it
back so that the next one overtakes it (reordering); a partition cuts every edge between a set
of followers and the rest of the swarm from t1 to t2 (by the message's sim time).

The model is pure. Who applies it: the receiving side of the estimate bus (bridge/bus/zenoh_bus.py)
in the processes, on whole steps in lockstep (``StepDelivery``) and on wall-clock delivery in
real time (``Fate.delay_s``); and the reference simulator (sim/reference.py) on whole steps,
exactly as lockstep does, so that a degraded lockstep run still reproduces it. The model lives
here, one floor below bridge/ (docs/design/layers.md), because the reference simulator must run
the very same code.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

CHANNEL_KEYS = ("loss", "burst", "delay_ms", "jitter_ms", "dup", "reorder", "seed")


@dataclass(frozen=True)
class ChannelSpec:
    """One edge's impairments. loss: mean probability a message is lost; burst: mean length of a
    loss burst in messages (> 1: a Gilbert-Elliott channel of mean loss rate ``loss``; 0 or 1:
    independent losses); delay_ms, jitter_ms: delivery delay, fixed plus uniform in
    [-jitter, +jitter] (never below 0); dup: probability a message arrives twice; reorder:
    probability it is held back one period more, so the next one overtakes it; seed: of the
    channel's generator (with the edge)."""

    loss: float = 0.0
    burst: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    dup: float = 0.0
    reorder: float = 0.0
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("loss", "dup", "reorder"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"network {name} must be a probability in [0, 1], got {v!r}")
        if not self.loss < 1.0:
            raise ValueError("network loss must be below 1 (a channel that loses everything is a partition)")
        for name in ("burst", "delay_ms", "jitter_ms"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0.0):
                raise ValueError(f"network {name} must be a finite number >= 0, got {v!r}")
        if self.burst > 1.0 and self.loss > self.burst / (1.0 + self.burst):
            raise ValueError(f"network loss {self.loss} with mean bursts of {self.burst} messages is not a "
                             f"Gilbert-Elliott channel (loss must be at most burst / (1 + burst) = "
                             f"{self.burst / (1.0 + self.burst):.3f})")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int) or self.seed < 0:
            raise ValueError(f"network seed must be an integer >= 0, got {self.seed!r}")

    @property
    def clean(self) -> bool:
        return (self.loss == 0.0 and self.delay_ms == 0.0 and self.jitter_ms == 0.0 and self.dup == 0.0
                and self.reorder == 0.0)

    @property
    def max_delay_s(self) -> float:
        return (self.delay_ms + self.jitter_ms) * 1e-3

    def with_values(self, **values) -> "ChannelSpec":
        unknown = sorted(set(values) - set(CHANNEL_KEYS))
        if unknown:
            raise ValueError(f"unknown network key(s) {unknown}; known: {', '.join(CHANNEL_KEYS)}")
        merged = {k: getattr(self, k) for k in CHANNEL_KEYS}
        merged.update(values)
        return ChannelSpec(**merged)


@dataclass(frozen=True)
class Partition:
    """From t_start_s to t_end_s of sim time, every edge between ``labels`` and the others is cut."""

    t_start_s: float
    t_end_s: float
    labels: frozenset[int]

    def __post_init__(self) -> None:
        if not (math.isfinite(self.t_start_s) and math.isfinite(self.t_end_s) and 0.0 <= self.t_start_s < self.t_end_s):
            raise ValueError(f"partition needs 0 <= t1 < t2, got {self.t_start_s}:{self.t_end_s}")
        if not self.labels or 0 in self.labels:
            raise ValueError(f"partition needs a non-empty set of follower labels, got {sorted(self.labels)}")

    def cuts(self, sender: int, receiver: int, t_s: float) -> bool:
        return self.t_start_s <= t_s < self.t_end_s and ((sender in self.labels) != (receiver in self.labels))


@dataclass(frozen=True)
class Fate:
    """What happens to one message on one edge."""

    lost: bool
    delay_s: float  # on top of the normal delivery
    duplicated: bool
    held_back: bool  # reordered: one period more


CLEAN_FATE = Fate(False, 0.0, False, False)  # what every draw gives on a clean channel
DRAW_BLOCK = 64  # messages' uniforms drawn at once (Channel._draw)


class Channel:
    """One directed edge's fates, message by message (step -1, 0, 1, ...), drawn in order from
    a generator seeded by (seed, sender, receiver): the same whatever order they are asked in.

    A clean channel (``ChannelSpec.clean``) draws nothing: each of its draws would give
    CLEAN_FATE (u < 0 is never true, and the delay is max(0 + (2u - 1) * 0, 0) = 0), and its
    generator is its own, so no other edge's stream moves. This is on every message of every
    lockstep step, where the draw and its Fate cost more than the rest of the delivery."""

    def __init__(self, spec: ChannelSpec, sender: int, receiver: int) -> None:
        self.spec = spec
        self.sender, self.receiver = sender, receiver
        self.clean = spec.clean
        self._rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([spec.seed, sender, receiver])))
        self._fates: list[Fate] = []
        self._u: list[float] = []  # the uniforms of the current block (_draw), and the next one's index
        self._u_next = 0
        self._bad = False  # the Gilbert-Elliott state of the last message drawn
        if spec.burst > 1.0 and spec.loss > 0.0:
            self._leave_bad = 1.0 / spec.burst  # r: mean burst length 1 / r
            self._enter_bad = spec.loss * self._leave_bad / (1.0 - spec.loss)  # q: loss = q / (q + r)
        else:
            self._leave_bad = self._enter_bad = None

    def fate(self, step: int) -> Fate:
        if self.clean:
            return CLEAN_FATE
        i = step + 1
        while len(self._fates) <= i:
            self._fates.append(self._draw())
        return self._fates[i]

    def _draw(self) -> Fate:
        s = self.spec
        # Five uniforms per message, one per question, always, so the sequence never shifts. They
        # are drawn DRAW_BLOCK messages at a time: the generator's doubles come in the same order
        # whatever the batch (random(5) twice is random(10)), and one call and one tolist per
        # block cost less than a call and five array reads per message.
        i = self._u_next
        if i == len(self._u):
            self._u, i = self._rng.random(5 * DRAW_BLOCK).tolist(), 0
        u0, u1, u2, u3 = self._u[i:i + 4]
        self._u_next = i + 5
        if self._enter_bad is None:
            lost = u0 < s.loss
        else:
            self._bad = (u0 >= self._leave_bad) if self._bad else (u0 < self._enter_bad)
            lost = self._bad
        delay = max(s.delay_ms + (2.0 * u1 - 1.0) * s.jitter_ms, 0.0) * 1e-3
        return Fate(bool(lost), delay, bool(u2 < s.dup), bool(u3 < s.reorder))


@dataclass(frozen=True)
class NetworkModel:
    """Every estimate edge's channel: ``default`` for all, ``edges`` for some (sender, receiver),
    and the partitions."""

    default: ChannelSpec = ChannelSpec()
    edges: dict = field(default_factory=dict)  # (sender, receiver) -> ChannelSpec
    partitions: tuple[Partition, ...] = ()

    @property
    def clean(self) -> bool:
        return self.default.clean and all(c.clean for c in self.edges.values()) and not self.partitions

    def spec(self, sender: int, receiver: int) -> ChannelSpec:
        return self.edges.get((sender, receiver), self.default)

    def channel(self, sender: int, receiver: int) -> Channel:
        return Channel(self.spec(sender, receiver), sender, receiver)

    def cut(self, sender: int, receiver: int, t_s: float) -> bool:
        return any(p.cuts(sender, receiver, t_s) for p in self.partitions)


class StepDelivery:
    """Lockstep and reference-simulator delivery on one edge: a message of step s is normally
    there for the receiver's step s + 1 (docs/design/time.md); its delay, counted in whole outer
    steps (rounded up), and being held back add to that. ``arrivals(k)`` is what reaches step k.

    Which steps were sent is the caller's (a silent or dead sender sends nothing); the fates do
    not depend on it.
    """

    def __init__(self, model: NetworkModel, sender: int, receiver: int, dt_s: float) -> None:
        self.channel = model.channel(sender, receiver)
        self.model = model
        self.sender, self.receiver = sender, receiver
        self.dt_s = dt_s
        spec = self.channel.spec
        self.max_lag_steps = self._lag_steps(spec.max_delay_s) + 1  # the oldest step that can still arrive
        # A clean channel with no partition delivers every message at the next step (CLEAN_FATE):
        # ``arrival_step`` is then step + 1 without asking (the lockstep hot path).
        self.direct = self.channel.clean and not model.partitions

    def _lag_steps(self, delay_s: float) -> int:
        return int(math.ceil(delay_s / self.dt_s - 1e-9)) if delay_s > 0.0 else 0

    def arrival_step(self, step: int, t_s: float) -> int | None:
        """The receiver step at which message ``step`` (stamped t_s) is delivered, None if it is
        lost (on the channel, or cut by a partition)."""
        if self.direct:
            return step + 1
        fate = self.channel.fate(step)
        if fate.lost or self.model.cut(self.sender, self.receiver, t_s):
            return None
        return step + 1 + self._lag_steps(fate.delay_s) + (1 if fate.held_back else 0)

    def candidate_steps(self, k: int) -> range:
        """The message steps that could arrive at receiver step k."""
        return range(max(k - 1 - self.max_lag_steps, -1), k)


class StepInbox:
    """What one receiver holds of each neighbour at each outer step, with the network emulated
    on whole steps (lockstep and the reference simulator: the one copy of those semantics).

    Step k: the neighbours' messages of step k - 1 have been sent (the bus waits for exactly
    those: ``needed``); each sent message's fate is decided once, when it is sent: lost, or
    delivered at a later step; ``advance(k, sent)`` takes in the newly sent messages and
    returns each neighbour's newest delivered message (None before the first). An older
    message delivered after a newer one (reordered, or delayed more) is stale and ignored.
    ``absent`` gives, per neighbour, the step windows in which it sends nothing (scheduled
    faults, sim/faults.py); ``gone`` holds neighbours known dead (nothing more will come).
    """

    def __init__(self, model: NetworkModel, receiver: int, neighbours, dt_s: float, absent=None) -> None:
        self.receiver = receiver
        self.neighbours = tuple(sorted(neighbours))
        self.deliveries = {j: StepDelivery(model, j, receiver, dt_s) for j in self.neighbours}
        self.absent = {j: tuple((absent or {}).get(j, ())) for j in self.neighbours}
        self.newest: dict = {j: None for j in self.neighbours}
        self.gone: set[int] = set()
        self.lost: dict[int, int] = {j: 0 for j in self.neighbours}  # sent messages that never arrive
        self._pending: dict[int, list] = {j: [] for j in self.neighbours}  # (arrival step, step, message)
        # Per neighbour, whether its messages all arrive at the next step (StepDelivery.direct):
        # ``advance`` then hands them over without the pending list (the same newest, in order).
        self._direct = {j: d.direct for j, d in self.deliveries.items()}

    def sends(self, j: int, step: int) -> bool:
        if j in self.gone:
            return False
        absent = self.absent[j]
        return not absent or not any(a <= step < b for a, b in absent)

    def needed(self, k: int) -> dict[int, int]:
        """The neighbours whose message of step k - 1 must be in before step k (and that step)."""
        sends = self.sends
        return {j: k - 1 for j in self.neighbours if sends(j, k - 1)}

    def advance(self, k: int, sent) -> dict:
        """Take in the messages of step k - 1 (``sent(j, step)``: the message, or None if it never
        came: the neighbour died) and return the newest delivered message of each neighbour."""
        for j in self.neighbours:
            direct = self._direct[j]
            msg = sent(j, k - 1) if self.sends(j, k - 1) else None
            if msg is not None:
                if direct:  # delivered at step k: taken now, its pending list always empty
                    self._take(j, k - 1, msg)
                else:
                    arrival = self.deliveries[j].arrival_step(k - 1, msg.t_s)
                    if arrival is None:
                        self.lost[j] += 1
                    else:
                        self._pending[j].append((arrival, k - 1, msg))
            pending = None if direct else self._pending[j]
            if pending:
                keep = []
                for arrival, step, msg in pending:
                    if arrival <= k:
                        self._take(j, step, msg)
                    else:
                        keep.append((arrival, step, msg))
                self._pending[j] = keep
        return self.newest

    def _take(self, j: int, step: int, msg) -> None:
        """Neighbour j's message of ``step`` has arrived: the newest, unless a later one came first."""
        held = self.newest[j]
        if held is None or step > held.step:
            self.newest[j] = msg


def rejoin_steps(model: NetworkModel, receiver: int, senders, dt_s: float, join_step: int) -> tuple[int, int]:
    """A replacement agent joining at join_step (lockstep): (restart, first). It starts its
    ``StepInbox`` afresh at step ``restart``, far enough back that what it holds at the join
    is what a receiver present all along would hold (every message still in flight by then was
    sent after it), so it cannot depend on when its process came up; and it takes in the
    messages of steps ``first`` = restart - 1 on (its senders must not publish those before it
    listens)."""
    lag = max((StepDelivery(model, j, receiver, dt_s).max_lag_steps for j in senders), default=0)
    restart = join_step - (lag + 2)
    return restart, restart - 1

