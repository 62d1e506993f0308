"""The autopilot node's lockstep handshake (bridge/nodes/autopilot_lockstep.py) against a stub
node: which stamps advance the clock, which get the reply again, which are refused."""
from __future__ import annotations

from types import SimpleNamespace

from bridge.nodes.autopilot_lockstep import APPLIED, NOW, LockstepHandshake


class StubCore:
    steps_per_outer = 4

    def __init__(self) -> None:
        self.steps, self.armed = 0, True

    @property
    def time_boot_ms(self) -> int:
        return self.steps  # 1 ms an inner step

    def step(self, n: int) -> None:
        self.steps += n


def stub_node():
    offboard, gcs = object(), object()
    stats = SimpleNamespace(resent_replies=0, lockstep_advances=0)
    node = SimpleNamespace(core=StubCore(), offboard_link=offboard, stats=stats, rejected=[], replies=[], flushed=0)
    node.reject = lambda reason, detail="": node.rejected.append(reason)
    node.send_state = node.replies.append
    node.flush_events = lambda: setattr(node, "flushed", node.flushed + 1)
    return node, offboard, gcs


def test_the_current_stamp_advances_one_period_and_is_answered():
    node, off, _ = stub_node()
    hs = LockstepHandshake(node)
    assert hs.stamp(off, 0, "setpoint") == NOW
    hs.setpoint_accepted(off)
    assert node.core.steps == 4 and node.replies == [off] and node.stats.lockstep_advances == 1


def test_a_disarmed_vehicle_answers_without_advancing():
    node, off, _ = stub_node()
    node.core.armed = False
    LockstepHandshake(node).setpoint_accepted(off)
    assert node.core.steps == 0 and node.replies == [off]


def test_the_step_already_applied_gets_its_reply_again_and_others_are_refused():
    node, off, gcs = stub_node()
    hs = LockstepHandshake(node)
    hs.setpoint_accepted(off)  # applies the period stamped 0
    assert hs.stamp(off, 0, "setpoint") == APPLIED and node.stats.resent_replies == 1 and len(node.replies) == 2
    assert hs.stamp(off, 8, "setpoint") is None and node.rejected == ["stale lockstep setpoint"]
    assert hs.stamp(gcs, 4, "tick") is None and node.rejected[-1] == "tick from GCS link in lockstep"
    assert node.core.steps == 4  # nothing refused moved the clock
