"""The compiled loop's parts against the general loop's: the network's deliveries made before the
run (sim/engine_network.py) against StepDelivery message by message, the pipelined exchange's
decay plan (agents/decay_kernel.py) against finite_time_decay_plan, and the gain rule's weights
(sim/engine_kernel.py) against PositionGains.law_weights, bit for bit."""
from __future__ import annotations

import math

import numpy as np
import pytest

from agents.decay_kernel import decay_plan_rates
from agents.finite_time import decay_rate_scalar, finite_time_decay_plan
from agents.follower_kernel import NB_A, NB_LAW, NB_SIZE
from agents.position import PositionGains
from sim.engine_kernel import law_weights_into, numpy_sum
from sim.engine_network import LOST, edge_arrivals
from sim.network import ChannelSpec, NetworkModel, Partition, StepDelivery

DT_S = 1.0 / 250.0
N_MESSAGES = 700  # more than DRAW_BLOCK's blocks of uniforms, ten times over


@pytest.mark.parametrize("spec,partitions", [
    (ChannelSpec(loss=0.2, seed=4), ()),
    (ChannelSpec(loss=0.3, burst=4.0, delay_ms=9.0, jitter_ms=7.0, reorder=0.2, seed=1), ()),
    (ChannelSpec(delay_ms=4.0), ()),
    (ChannelSpec(jitter_ms=12.0, dup=0.5, seed=9), ()),
    (ChannelSpec(), (Partition(0.2, 0.9, frozenset({2})),)),
], ids=["loss", "burst-delay-jitter-reorder", "delay", "jitter-dup", "partition"])
def test_edge_arrivals_are_step_delivery(spec, partitions):
    model = NetworkModel(spec, {}, partitions)
    for sender, receiver in ((0, 1), (3, 2), (2, 3)):
        delivery = StepDelivery(model, sender, receiver, DT_S)
        expected = []
        for s in range(-1, N_MESSAGES - 1):
            arrival = delivery.arrival_step(s, max(s, 0) * DT_S)
            expected.append(LOST if arrival is None else arrival)
        got = edge_arrivals(model, sender, receiver, DT_S, N_MESSAGES)
        np.testing.assert_array_equal(got, expected)
    assert (got >= LOST).any() or spec.loss == 0.0


def test_decay_plan_rates_bit_for_bit():
    rng = np.random.default_rng(3)
    out = np.empty(11)
    for x in [0.0, -0.0, 1e-9, -3.0, 250.0, *rng.normal(0.0, 2.0, 50), *rng.normal(0.0, 1e-4, 50)]:
        for eta, alpha in ((1.0, 0.6), (4.0, 0.35), (0.5, 0.9)):
            decay_plan_rates(float(x), eta, alpha, DT_S, out)
            expected = [finite_time_decay_plan(float(x), eta, alpha, DT_S, m) for m in range(out.shape[0])]
            assert out.tolist() == expected, (x, eta, alpha)


def test_decay_plan_step_0_is_the_one_step_decay():
    """The plan's step 0 starts from |x| itself, so it is the Jacobi exchange's decay of (14)
    over one step, bit for bit (the two exchanges share one decay)."""
    rng = np.random.default_rng(4)
    for x in [0.0, 1e-9, -3.0, 250.0, *rng.normal(0.0, 2.0, 200), *rng.normal(0.0, 1e-4, 200)]:
        for eta, alpha in ((1.0, 0.6), (4.0, 0.35), (0.5, 0.9)):
            assert finite_time_decay_plan(float(x), eta, alpha, DT_S, 0) == decay_rate_scalar(float(x), eta, alpha, DT_S)


@pytest.mark.parametrize("n", [1, 2, 5, 7, 8, 9, 15, 16, 17, 40])
def test_numpy_sum_is_numpy(n):
    w = np.random.default_rng(n).uniform(0.0, 3.0, n)
    assert numpy_sum(w) == float(w.sum())


@pytest.mark.parametrize("cap,leader", [(3.0, 0), (3.0, -1), (2.5, 2), (math.inf, 1), (40.0, 0)])
def test_law_weights_into_is_the_gain_rule(cap, leader):
    gains = PositionGains(degree_cap=cap)
    rng = np.random.default_rng(11)
    for n in (2, 3, 9, 16):
        if leader >= n:
            continue
        w = rng.uniform(0.2, 2.0, n) * (rng.uniform(size=n) > 0.3)
        if leader >= 0:
            w[leader] = 1.0  # the leader's link (its weight leaves room under every cap above)
        nbc = np.zeros((n, NB_SIZE))
        nbc[:, NB_A] = w
        law_weights_into(nbc, leader, cap)
        assert nbc[:, NB_LAW].tolist() == gains.law_weights(w, leader).tolist()
