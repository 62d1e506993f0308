"""The one wall-clock network emulation (bridge/bus/emulation.py): an edge's fates become
deliveries, for the estimate bus in real time and the MAVLink links alike."""
from __future__ import annotations

import threading
import time

import pytest

from bridge.bus.emulation import EdgeEmulation, RealtimeNetwork, held_back_s
from bridge.mavlink.link_emulation import AGENT_LINK_ID, LINK_HELD_BACK_S, Impairment
from sim.network import Channel, ChannelSpec, NetworkModel, Partition


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


class Msg:
    def __init__(self, step, dt=0.01):
        self.step, self.t_s = step, step * dt


def test_an_edge_follows_its_channels_fates_by_index():
    spec = ChannelSpec(loss=0.3, delay_ms=5.0, jitter_ms=5.0, dup=0.2, reorder=0.1, seed=7)
    clock = Clock()
    edge = EdgeEmulation(spec, 3, 1, held_back_s=0.05, clock=clock)
    fates = Channel(spec, 3, 1)
    for index in range(2000):
        fate = fates.fate(index)
        now = edge.push(index, index)
        delay = fate.delay_s + (0.05 if fate.held_back else 0.0)
        copies = 2 if fate.duplicated else 1
        assert now == ([] if fate.lost or delay > 0 else [index] * copies)
        if not fate.lost and delay > 0:
            clock.now += delay - 1e-9
            assert index not in edge.due()
            clock.now += 2e-9
            assert edge.due() == [index] * copies
            assert edge.next_due_in_s() is None
    assert edge.lost == sum(fates.fate(i).lost for i in range(2000)) > 0
    assert edge.duplicated > 0 and edge.delayed > 0


def test_an_edge_indexes_by_arrival_count_unless_told_and_a_cut_loses():
    spec = ChannelSpec(loss=0.5, seed=1)
    by_count, by_index = EdgeEmulation(spec, 1, 2, 0.0), EdgeEmulation(spec, 1, 2, 0.0)
    kept_count = [i for i in range(200) if by_count.push(i)]
    kept_index = [i for i in range(200) if by_index.push(i, i)]
    assert kept_count == kept_index  # the arrival count is the index
    clean = EdgeEmulation(ChannelSpec(), 1, 2, 0.0)
    assert clean.push("a", 5) == ["a"] and clean.push("b", 6, cut=True) == [] and clean.lost == 1


def test_held_items_come_out_in_due_order_and_say_when():
    clock = Clock()
    edge = EdgeEmulation(ChannelSpec(delay_ms=10.0, jitter_ms=9.0, seed=3), 1, 2, 0.0, clock)
    for i in range(50):
        assert edge.push(i) == []
    first = edge.next_due_in_s()
    assert 0.001 <= first <= 0.019
    clock.now = 1.0
    out = edge.due()
    assert sorted(out) == list(range(50)) and out != list(range(50))  # jitter reorders
    assert edge.next_due_in_s() is None


def test_the_link_impairment_is_an_edge_with_the_links_hold_back():
    imp = Impairment(ChannelSpec(reorder=1.0, seed=2), sender=AGENT_LINK_ID + 1, receiver=1, clock=Clock())
    assert isinstance(imp, EdgeEmulation) and imp.held_back_s == LINK_HELD_BACK_S
    assert imp.push("p") == [] and imp.next_due_in_s() == pytest.approx(LINK_HELD_BACK_S)


def test_an_estimate_held_back_waits_one_period_more():
    assert held_back_s(ChannelSpec(delay_ms=30.0), 0.01) == pytest.approx(0.03)
    assert held_back_s(ChannelSpec(delay_ms=5.0), 0.01) == pytest.approx(0.01)
    assert held_back_s(ChannelSpec(), None) == 0.0


def test_realtime_network_delivers_now_loses_cuts_and_hands_delayed_messages_over_later():
    network = NetworkModel(edges={(2, 1): ChannelSpec(delay_ms=20.0), (3, 1): ChannelSpec(loss=0.5, seed=4)},
                           partitions=(Partition(1.0, 2.0, frozenset({4})),))
    got, lost = [], []
    came = threading.Event()

    def deliver(j, m):
        got.append((j, m.step))
        came.set()

    rt = RealtimeNetwork(network, 1, [2, 3, 4], 0.01, deliver, lost.append)
    rt.start("test-delay")
    try:
        rt.receive(4, Msg(50))  # t = 0.5 s: before the partition, clean edge: now
        rt.receive(4, Msg(150))  # t = 1.5 s: cut
        assert got == [(4, 50)] and lost == [4]
        for s in range(100):
            rt.receive(3, Msg(s))
        ch = Channel(network.spec(3, 1), 3, 1)
        assert lost.count(3) == sum(ch.fate(s).lost for s in range(100)) > 0
        assert [s for j, s in got if j == 3] == [s for s in range(100) if not ch.fate(s).lost]
        came.clear()
        t0 = time.monotonic()
        rt.receive(2, Msg(7))
        assert (2, 7) not in got
        assert came.wait(2.0) and got[-1] == (2, 7)
        assert time.monotonic() - t0 >= 0.019
    finally:
        rt.stop()
