"""The emulated network (sim/network.py), the lockstep delivery on whole steps, and the link
emulation (bridge/mavlink/link_emulation.py): measured statistics against what was asked."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bridge.mavlink.link_emulation import Impairment
from sim.network import Channel, ChannelSpec, NetworkModel, Partition, StepInbox, StepDelivery

N = 40000


def fates(spec, n=N, edge=(1, 2)):
    ch = Channel(spec, *edge)
    return [ch.fate(s) for s in range(-1, n - 1)]


def test_independent_loss_rate_matches():
    lost = np.array([f.lost for f in fates(ChannelSpec(loss=0.3, seed=4))])
    assert abs(lost.mean() - 0.3) < 0.01
    # independent: the chance a loss follows a loss is the loss rate itself
    assert abs(lost[1:][lost[:-1]].mean() - 0.3) < 0.02


def test_gilbert_elliott_has_the_asked_loss_rate_and_mean_burst_length():
    lost = np.array([f.lost for f in fates(ChannelSpec(loss=0.2, burst=5.0, seed=9), n=200000)])
    assert abs(lost.mean() - 0.2) < 0.01
    edges = np.flatnonzero(np.diff(np.concatenate([[0], lost.astype(int), [0]])))
    bursts = edges[1::2] - edges[0::2]
    assert abs(bursts.mean() - 5.0) < 0.25  # mean burst length in messages


def test_delay_jitter_dup_and_reorder_rates():
    fs = fates(ChannelSpec(delay_ms=20.0, jitter_ms=5.0, dup=0.1, reorder=0.05, seed=2))
    d = np.array([f.delay_s for f in fs])
    assert d.min() >= 0.015 - 1e-12 and d.max() <= 0.025 + 1e-12
    assert abs(d.mean() - 0.020) < 2e-4 and abs(d.std() - 0.005 / math.sqrt(3)) < 2e-4  # uniform +-5 ms
    assert abs(np.mean([f.duplicated for f in fs]) - 0.1) < 0.01
    assert abs(np.mean([f.held_back for f in fs]) - 0.05) < 0.005


def test_fates_depend_on_the_seed_and_the_edge_only_not_on_the_order_they_are_asked_in():
    spec = ChannelSpec(loss=0.5, seed=1)
    a = Channel(spec, 1, 2)
    forward = [a.fate(s).lost for s in range(-1, 200)]
    b = Channel(spec, 1, 2)
    b.fate(150)  # asked out of order first
    assert [b.fate(s).lost for s in range(-1, 200)] == forward
    assert [Channel(spec, 2, 1).fate(s).lost for s in range(-1, 200)] != forward
    assert [Channel(ChannelSpec(loss=0.5, seed=2), 1, 2).fate(s).lost for s in range(-1, 200)] != forward


@pytest.mark.parametrize("values, words", [
    ({"loss": 1.0}, "below 1"), ({"loss": -0.1}, "probability"), ({"delay_ms": -1}, ">= 0"),
    ({"loss": 0.9, "burst": 2.0}, "Gilbert-Elliott"), ({"seed": -1}, "seed"), ({"dup": 2}, "probability"),
])
def test_impossible_channels_are_refused_naming_the_key(values, words):
    with pytest.raises(ValueError, match=words):
        ChannelSpec(**values)


def test_a_partition_cuts_only_edges_across_it_and_only_in_its_window():
    p = Partition(6.0, 8.0, frozenset({3}))
    assert p.cuts(3, 1, 6.0) and p.cuts(1, 3, 7.9) and not p.cuts(1, 2, 7.0)
    assert not p.cuts(3, 1, 5.99) and not p.cuts(3, 1, 8.0)
    with pytest.raises(ValueError):
        Partition(8.0, 6.0, frozenset({3}))


class Msg:
    def __init__(self, step, dt=0.01):
        self.step, self.t_s = step, step * dt


def test_step_delivery_counts_delay_in_whole_steps_and_newest_wins():
    dt = 0.01
    model = NetworkModel(ChannelSpec(delay_ms=25.0))  # 2.5 steps: 3 steps late
    d = StepDelivery(model, 2, 1, dt)
    assert d.arrival_step(10, 0.1) == 10 + 1 + 3
    inbox = StepInbox(model, 1, [2], dt)
    newest = []
    for k in range(0, 12):
        newest.append(inbox.advance(k, lambda j, s: Msg(s, dt))[2])
    # message s reaches step s + 4: at step k the newest is k - 4
    assert [m.step if m else None for m in newest] == [None, None, None, -1, 0, 1, 2, 3, 4, 5, 6, 7]


def test_step_inbox_loses_counts_and_skips_absent_and_gone_senders():
    dt = 0.01
    model = NetworkModel(ChannelSpec(loss=0.5, seed=3))
    inbox = StepInbox(model, 1, [0, 2], dt, absent={2: [(5, 8)]})
    for k in range(0, 12):
        assert 2 not in inbox.needed(k) or not (5 <= k - 1 < 8)
        inbox.advance(k, lambda j, s: Msg(s, dt))
    ch = Channel(ChannelSpec(loss=0.5, seed=3), 2, 1)
    sent = [s for s in range(-1, 11) if not 5 <= s < 8]
    assert inbox.lost[2] == sum(ch.fate(s).lost for s in sent)
    inbox.gone.add(0)
    assert 0 not in inbox.needed(12)


def test_the_link_impairment_loses_and_delays_as_asked():
    clock = [0.0]
    imp = Impairment(ChannelSpec(loss=0.2, delay_ms=10.0, seed=5), 1, 100001, clock=lambda: clock[0])
    out = []
    for i in range(5000):
        out += imp.push(i)
        clock[0] += 0.001
        out += imp.due()
    clock[0] += 1.0
    out += imp.due()
    assert abs(imp.lost / 5000 - 0.2) < 0.02 and len(out) == 5000 - imp.lost
    assert out == sorted(out)  # a fixed delay keeps the order
