"""What the estimate bus holds (bridge/bus/inbox.py Mailbox) and its lockstep inbox, with a
stand-in for the transport; and the liveliness record (bridge/bus/presence.py)."""
from __future__ import annotations

import threading

import pytest

from bridge.bus.inbox import BusTimeout, LockstepInbox, Mailbox
from bridge.bus.presence import Presence
from sim.faults import NEVER
from sim.network import ChannelSpec, NetworkModel, StepInbox

DT_S = 0.01


class Msg:
    def __init__(self, label, step):
        self.label, self.step, self.t_s = label, step, step * DT_S


class Receiver:
    """The transport: ``sent`` holds what each neighbour has published; drain and receive_one
    put it into the mailbox."""

    def __init__(self, mailbox):
        self.mailbox, self.closing = mailbox, False
        self.sent: dict[int, list] = {}
        self.waits = 0

    def drain(self, labels):
        for j in labels:
            for msg in self.sent.pop(j, []):
                self.mailbox.put(j, msg)

    def receive_one(self, label):
        self.waits += 1
        self.drain([label])


def lockstep(neighbours, network=None, absent=None, lost=(), alive=None):
    mailbox = Mailbox(neighbours, None)
    rx = Receiver(mailbox)
    inbox = LockstepInbox(network or NetworkModel(), 1, frozenset(neighbours), DT_S, absent, mailbox, rx,
                          lambda: set(lost), lambda: set(neighbours if alive is None else alive))
    return inbox, rx, mailbox


def test_the_mailbox_keeps_the_newest_refuses_stale_steps_and_the_last_steps():
    box = Mailbox([2], keep_steps=3)
    assert box.put(2, Msg(2, 5)) and not box.put(2, Msg(2, 5)) and not box.put(2, Msg(2, 4))
    for s in (6, 7, 8):
        assert box.put(2, Msg(2, s))
    assert box.newest(2).step == 8 and box.at(2, 5) is None and box.at(2, 6).step == 6
    assert box.missing({2: 8}) == {} and box.missing({2: 9}) == {2: 9}
    everything = Mailbox([2], keep_steps=None)
    for s in range(20):
        everything.put(2, Msg(2, s))
    everything.forget_before(15)
    assert everything.at(2, 14) is None and everything.at(2, 15).step == 15
    assert everything.sent_at([2], 19)[2].step == 19


def test_collect_waits_for_step_k_minus_1_and_matches_the_step_inbox():
    network = NetworkModel(ChannelSpec(loss=0.3, delay_ms=15.0, reorder=0.2, seed=5))
    inbox, rx, mailbox = lockstep([0, 2], network)
    reference = StepInbox(network, 1, [0, 2], DT_S)
    for k in range(40):
        rx.sent = {j: [Msg(j, k - 1)] for j in (0, 2)}
        got = inbox.collect(k, timeout_s=1.0)
        want = reference.advance(k, lambda j, s: Msg(j, s))
        assert {j: m and m.step for j, m in got.items()} == {j: m and m.step for j, m in want.items()}
        assert mailbox.at(0, k - 3) is None  # what no later step can use is forgotten
    assert inbox.lost == reference.lost and sum(inbox.lost.values()) > 0
    assert inbox.max_lag_steps() == 3  # 15 ms: 2 steps late, held back one more


def test_collect_raises_bus_timeout_naming_the_missing_and_calls_on_wait():
    inbox, rx, _ = lockstep([0, 2])
    rx.sent = {0: [Msg(0, 4)]}
    waited = []
    with pytest.raises(BusTimeout, match=r"step 5: no message from neighbour\(s\) \[2\]") as exc:
        inbox.collect(5, timeout_s=0.25, on_wait=lambda: waited.append(1))
    assert exc.value.missing == {2: 4} and waited and rx.waits > 0


def test_a_neighbour_whose_token_went_is_gone_from_the_step_that_needs_it():
    inbox, rx, _ = lockstep([0, 2], lost={2})
    rx.sent = {0: [Msg(0, 4)], 2: [Msg(2, 4)]}
    assert inbox.collect(5, 1.0)[2].step == 4 and inbox.gone == set()  # its message is in: not gone yet
    rx.sent = {0: [Msg(0, 5)]}
    got = inbox.collect(6, 1.0)
    assert inbox.gone == {2} and got[2].step == 4 and got[0].step == 5
    rx.sent = {0: [Msg(0, 6)]}
    assert 2 not in inbox.steps.needed(7) and inbox.collect(7, 1.0)[0].step == 6


def test_a_neighbour_due_to_rejoin_is_waited_for_though_its_old_token_went():
    inbox, rx, _ = lockstep([0, 2], absent={2: [(3, 6)]}, lost={2})
    for k in range(6):  # absent for steps 3..5: nothing asked of it
        rx.sent = {0: [Msg(0, k - 1)], 2: [Msg(2, k - 1)] if not 3 <= k - 1 < 6 else []}
        inbox.collect(k, 1.0)
    rx.sent = {0: [Msg(0, 6)]}
    with pytest.raises(BusTimeout) as exc:  # back at step 6: its new process has not been heard
        inbox.collect(7, 0.1)
    assert exc.value.missing == {2: 6} and inbox.gone == set()
    never, _, _ = lockstep([0, 2], absent={2: [(3, NEVER)]}, lost={2})
    assert not never._awaiting_rejoin(2, 7)  # killed for good: nothing to wait for


def test_pace_waits_for_live_neighbours_only():
    inbox, rx, mailbox = lockstep([0, 2], alive={0})
    rx.sent = {0: [Msg(0, 4)]}
    assert inbox.pace(5, 1.0)  # 2 is not alive: it does not hold the vehicle
    assert not inbox.pace(6, 0.05)  # 0 has not sent step 5
    inbox.restart()
    assert isinstance(inbox.steps, StepInbox) and inbox.steps.absent == {0: (), 2: ()}


def test_presence_reports_a_lost_neighbour_once_and_counts_its_processes():
    lost = []
    p = Presence(1, frozenset({2}), lost.append)
    p.changed(1, True)  # its own token: ignored
    p.changed(2, True), p.changed(3, True)
    assert p.alive == {2, 3} and p.wait_alive({1, 2, 3}, 0.0)
    p.changed(3, False)  # not a neighbour: no loss
    p.changed(2, False), p.changed(2, False)
    assert lost == [2] and p.lost == {2} and p.alive == set()
    assert not p.wait_process(2, 2, 0.0)
    p.changed(2, True)
    assert p.lost == set() and p.wait_process(2, 2, 0.0) and not p.wait_process(2, 3, 0.0)
    p.close()
    p.changed(2, False)  # closing: a token that goes is no loss
    assert lost == [2] and not p.wait_alive({2}, 5.0)


def test_a_wait_for_a_token_returns_when_it_comes():
    p = Presence(1, frozenset({2}))
    threading.Timer(0.05, p.changed, (2, True)).start()
    assert p.wait_alive({2}, 5.0)
