"""The network model's decisions for the compiled loop, made before the run (sim/engine.py):
for every edge j -> i of the followers' inboxes, the receiver step at which each message of
steps -1 .. K - 2 arrives (``LOST`` if it never does), exactly as sim/network.py
``StepDelivery.arrival_step`` decides it message by message.

A channel's fates are its generator's uniforms, five per message, in order (``Channel._draw``):
drawn here in one call (numpy's doubles come in the same order whatever the batch), then the
loss (independent, or the Gilbert-Elliott chain), the delay in whole steps and the hold-back
decided on the whole array.
"""
from __future__ import annotations

import numpy as np

from agents.jit import kernel
from sim.engine_kernel import R_NO_MESSAGE, R_OFF_SLOT, R_STALE
from sim.network import DRAW_BLOCK, NetworkModel, StepDelivery

LOST = np.iinfo(np.int64).max // 2  # the arrival step of a message that never arrives
UNIFORMS_PER_MESSAGE = 5  # Channel._draw: loss, delay, duplicate, reorder, one spare
STEP_ROUND_S = 1e-9  # StepDelivery._lag_steps: a delay of exactly n steps is n, not n + 1


@kernel
def gilbert_elliott(u0, enter_bad, leave_bad):
    """Channel._draw's loss chain over the messages' first uniforms: lost flags, in order."""
    lost = np.empty(u0.shape[0], dtype=np.bool_)
    bad = False
    for m in range(u0.shape[0]):
        bad = (u0[m] >= leave_bad) if bad else (u0[m] < enter_bad)
        lost[m] = bad
    return lost


def edge_arrivals(model: NetworkModel, sender: int, receiver: int, dt_s: float, n_messages: int) -> np.ndarray:
    """Arrival steps of messages -1 .. n_messages - 2 on the edge sender -> receiver (int64,
    index s + 1), message s stamped t = s dt (the initial one t = 0)."""
    steps = np.arange(-1, n_messages - 1)
    delivery = StepDelivery(model, sender, receiver, dt_s)
    if delivery.direct:
        return steps + 1
    spec = delivery.channel.spec
    if delivery.channel.clean:
        lost = np.zeros(n_messages, dtype=bool)
        lag = np.zeros(n_messages, dtype=np.int64)
        held = np.zeros(n_messages, dtype=bool)
    else:
        rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([spec.seed, sender, receiver])))
        blocks = -(-n_messages // DRAW_BLOCK)
        u = rng.random(UNIFORMS_PER_MESSAGE * DRAW_BLOCK * blocks).reshape(-1, UNIFORMS_PER_MESSAGE)[:n_messages]
        if spec.burst > 1.0 and spec.loss > 0.0:
            leave = 1.0 / spec.burst
            lost = gilbert_elliott(np.ascontiguousarray(u[:, 0]), spec.loss * leave / (1.0 - spec.loss), leave)
        else:
            lost = u[:, 0] < spec.loss
        delay_s = np.maximum(spec.delay_ms + (2.0 * u[:, 1] - 1.0) * spec.jitter_ms, 0.0) * 1e-3
        lag = np.where(delay_s > 0.0, np.ceil(delay_s / dt_s - STEP_ROUND_S), 0.0).astype(np.int64)
        held = u[:, 3] < spec.reorder
    t_s = np.maximum(steps, 0) * dt_s
    cut = np.zeros(n_messages, dtype=bool)
    for p in model.partitions:
        if (sender in p.labels) != (receiver in p.labels):
            cut |= (p.t_start_s <= t_s) & (t_s < p.t_end_s)
    arrival = steps + 1 + lag + held.astype(np.int64)
    return np.where(lost | cut, LOST, arrival)


def max_lag_steps(model: NetworkModel, edges, dt_s: float) -> int:
    """The most steps a message can be late on any of the edges (StepDelivery.max_lag_steps)."""
    return max((StepDelivery(model, j, i, dt_s).max_lag_steps for j, i in edges), default=0)


def lost_counts(arrivals: np.ndarray) -> int:
    """Messages of one or more edges that never arrive."""
    return int(np.count_nonzero(arrivals >= LOST))


def reason_text(reason: int, value: float, timeout_s: float) -> str:
    """NeighbourTrust.inbox's reason for a change (sim/engine_kernel.py R_ codes)."""
    if reason == R_NO_MESSAGE:
        return "no message yet"
    if reason == R_STALE:
        return f"its newest message is {value:.3f} s old (bound {timeout_s:g} s)"
    if reason == R_OFF_SLOT:
        return f"fresh, but {value:.2f} m off its slot"
    return "a fresh message, in formation"

