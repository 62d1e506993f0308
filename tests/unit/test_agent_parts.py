"""The agent's parts that need no process: its schedule, its step index, its clock mapping, its
step gate, its OFFBOARD engagement against a scripted link, and its log tables."""
from __future__ import annotations

import json
import threading

import pytest
from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink.offboard import CommandRefused
from bridge.mavlink.offboard_endpoint import LinkError
from bridge.nodes.agent import StampClock
from bridge.nodes.agent_options import AgentError, AgentOptions
from bridge.nodes.agent_schedule import OwnFaults, own_faults
from bridge.nodes.engagement import LOCKSTEP_OFFBOARD_ATTEMPTS, OFFBOARD_ATTEMPTS, Engagement, check_clock_skew
from bridge.nodes.lockstep_loop import StepGate
from bridge.nodes.protocol import ExitCode
from bridge.nodes.realtime_loop import JOIN_AFTER_S, joins_late, step_index
from bridge.runs.series import TIMING_COLUMNS, TRUST_COLUMNS, append_counters, write_table
from bridge.scenario.overrides import apply_overrides
from bridge.scenario.reader import load_scenario
from sim.modes import Mode
from sim.faults import NEVER


def test_the_exit_codes_the_launcher_reads_keep_their_numbers():
    assert (ExitCode.CONTROLLER_FAILED, ExitCode.KILLED, ExitCode.USAGE) == (4, 137, 2)


def test_an_agents_own_faults_in_steps():
    s = apply_overrides(load_scenario("paper"), {"fault": ["t=6 kill agent 2", "t=8 restart agent 2",
                                                            "t=10 stop agent 2 for 1 s", "t=12 stop agent 1 for 1 s"]})
    first = own_faults(s, 2, 0, lockstep=True)
    assert first.exit_step == 1500  # t = 6 s at 250 Hz
    assert first.silent_windows == ((1500, 2000), (2500, 2750))  # killed to the restart; the stop
    replacement = own_faults(s, 2, 2000, lockstep=True)
    assert replacement.exit_step is None and replacement.silent_windows == ((2500, 2750),)  # from its join on
    assert own_faults(s, 2, 0, lockstep=False) == OwnFaults(None, ())
    assert own_faults(s, 3, 0, lockstep=True) == OwnFaults(None, ())
    assert [first.silent(k) for k in (2499, 2500, 2749, 2750)] == [False, True, True, False]
    assert [first.resumes(k) for k in (2500, 2750, 2751)] == [False, True, False]


def test_a_kill_at_step_0_or_a_stop_to_the_end_is_not_the_processes():
    s = apply_overrides(load_scenario("paper"), {"fault": ["t=0 kill agent 2"]})
    assert own_faults(s, 2, 0, lockstep=True).exit_step is None  # the first step a kill can end is 1
    assert own_faults(s, 2, NEVER, lockstep=True).silent_windows == ()


def test_the_real_time_step_index_follows_the_swarm_clock_and_never_goes_back():
    dt = 0.004
    assert step_index(0.0, dt, -1) == (0, True)
    assert step_index(1.0011, dt, 249) == (250, True)
    assert step_index(-0.5, dt, -1) == (0, False)  # never below step 0; far from it: not published
    k, publish = step_index(1.0001, dt, 250)  # a state less than half a period newer: the next index,
    assert k == 251 and publish is True  # still within a step of t / dt
    k, publish = step_index(1.0001, dt, 251)  # two ahead of its state time: not published
    assert k == 252 and publish is False


def test_an_agent_starting_after_the_swarm_flies_joins_it():
    assert not joins_late(0.0, 1) and not joins_late(JOIN_AFTER_S, 1)
    assert joins_late(JOIN_AFTER_S + 0.001, 1)


def test_the_stamp_clock_keeps_the_fastest_delivery():
    c = StampClock()
    assert c.state_time(1000, 5.3) == pytest.approx(5.3)
    assert c.state_time(1004, 5.302) == pytest.approx(5.302)  # faster: the offset shrinks to 4.298
    assert c.state_time(1008, 5.4) == pytest.approx(1.008 + 4.298)  # slower: the offset stays
    assert c.offset_s == pytest.approx(4.298)


def test_the_step_gate_holds_at_its_step_until_allowed():
    paused = []
    gate = StepGate(3, paused.append)
    gate.wait_for(2)  # before the gate: no wait
    done = threading.Event()
    waiter = threading.Thread(target=lambda: (gate.wait_for(3), done.set()), daemon=True)
    waiter.start()
    assert not done.wait(0.1) and paused == [3]
    gate.allow(4)
    assert done.wait(5.0)
    waiter.join(5.0)


def test_an_agent_refuses_to_engage_when_its_clock_is_off_beyond_the_bound():
    with pytest.raises(AgentError, match=r"\+25.0 ms off the Zenoh router's \(bound 10 ms\).*lockstep"):
        check_clock_skew(0, 0.025, 0.01)
    check_clock_skew(0, -0.004, 0.01)  # inside the bound
    check_clock_skew(0, 5.0, 0.0)  # the bound off
    check_clock_skew(0, None, 0.01)  # no router: one machine, one clock


class ScriptedLink:
    """An OffboardLink stand-in: set_offboard raises the scripted errors in turn, then accepts."""

    def __init__(self, refusals=(), custom_mode=Mode.OFFBOARD.custom_mode, in_offboard=True) -> None:
        self.refusals = list(refusals)
        self.calls: list[str] = []
        self.custom_mode = custom_mode
        self.offboard = in_offboard
        self.keepalive = None

    def set_offboard(self) -> None:
        self.calls.append("set_offboard")
        if self.refusals:
            raise self.refusals.pop(0)

    def arm(self) -> None:
        self.calls.append("arm")

    def drain(self) -> None:
        pass

    def current_mode(self, timeout_s: float) -> int:
        return self.custom_mode

    def in_offboard(self):
        return self.offboard

    def request_offboard_nowait(self) -> None:
        self.calls.append("request_offboard")


def _engagement(link, reengage=True) -> Engagement:
    return Engagement(link, 1, AgentOptions(lockstep=True, duration_s=1.0, stream_setpoints=3), reengage, 0.4)


def test_lockstep_engagement_streams_again_while_offboard_is_refused():
    link = ScriptedLink([LinkError("MAV_CMD_DO_SET_MODE refused")] * (LOCKSTEP_OFFBOARD_ATTEMPTS - 1))
    sent = []
    e = _engagement(link)
    e.engage_lockstep(lambda: sent.append(1))
    assert len(sent) == 3 * LOCKSTEP_OFFBOARD_ATTEMPTS  # a stream before each request
    assert link.calls == ["set_offboard"] * LOCKSTEP_OFFBOARD_ATTEMPTS + ["arm"] and e.engaged


def test_lockstep_engagement_gives_up_after_its_attempts_or_on_another_error():
    link = ScriptedLink([LinkError("MAV_CMD_DO_SET_MODE refused")] * LOCKSTEP_OFFBOARD_ATTEMPTS)
    with pytest.raises(LinkError, match="refused"):
        _engagement(link).engage_lockstep(lambda: None)
    link = ScriptedLink([LinkError("no answer")])
    with pytest.raises(LinkError, match="no answer"):
        _engagement(link).engage_lockstep(lambda: None)
    assert link.calls == ["set_offboard"]


def test_a_vehicle_found_out_of_offboard_is_engaged_again_after_a_stream():
    e = _engagement(ScriptedLink(custom_mode=Mode.OFFBOARD.custom_mode))
    e.check_mode_lockstep(100, 0.4, "resuming after a stop")
    assert not any(e.reengage_due(k) for k in range(100, 110))  # in OFFBOARD: nothing to do
    link = ScriptedLink(custom_mode=Mode.HOLD.custom_mode)
    e = _engagement(link)
    e.check_mode_lockstep(100, 0.4, "resuming after a stop")
    assert [k for k in range(100, 110) if e.reengage_due(k)] == [103]  # after stream_setpoints steps
    e.select_offboard_lockstep(103, 0.412)
    assert link.calls == ["set_offboard", "arm"] and e.reengagements == 1 and not e.reengage_due(103)
    e = _engagement(ScriptedLink(custom_mode=Mode.HOLD.custom_mode), reengage=False)
    e.check_mode_lockstep(100, 0.4, "joining")
    assert not any(e.reengage_due(k) for k in range(100, 110))


def test_a_failed_re_engagement_ends_the_agent_naming_the_step():
    e = _engagement(ScriptedLink([LinkError("no answer")]))
    with pytest.raises(AgentError, match="re-engaging OFFBOARD at step 7: no answer"):
        e.select_offboard_lockstep(7, 0.028)


def test_real_time_offboard_request_gives_up_on_a_final_refusal():
    refused = CommandRefused("MAV_CMD_DO_SET_MODE denied", mavlink.MAV_CMD_DO_SET_MODE, mavlink.MAV_RESULT_DENIED)
    link = ScriptedLink([refused])
    with pytest.raises(CommandRefused):
        _engagement(link).request_offboard_streaming()
    assert link.calls == ["set_offboard"]
    assert OFFBOARD_ATTEMPTS > 1


def test_real_time_watch_puts_an_engaged_vehicle_back_in_offboard_once_per_retry_period():
    link = ScriptedLink(in_offboard=False)
    e = _engagement(link)
    e.watch_mode(5.0, joined_now=False)
    assert link.calls == []  # not engaged yet: not this agent's to put back
    e.watch_mode(5.0, joined_now=True)  # a replacement takes the vehicle over
    e.watch_mode(5.004, joined_now=False)  # within REENGAGE_RETRY_S: asked once
    assert link.calls == ["request_offboard"] and e.reengagements == 1
    link.offboard = True
    e.watch_mode(5.008, joined_now=False)
    assert e.reengagements == 1


def test_log_tables_write_a_header_once_and_append_for_a_replacement(tmp_path):
    path = tmp_path / "agent1_trust.csv"
    write_table(path, TRUST_COLUMNS, [(1.5, 2, 0, 'stale "10 ms"')])
    write_table(path, TRUST_COLUMNS, [(2.0, 2, 1, "fresh")], append=True)
    assert path.read_text().splitlines() == ["t_s,neighbour,trusted,reason", "1.5,2,0,\"stale '10 ms'\"",
                                             '2.0,2,1,"fresh"']
    write_table(path, TIMING_COLUMNS, [(0, 0.0, 12.25, 0.004)])  # not appending: a new file
    assert path.read_text().splitlines() == ["step,t_s,wall_s,neighbour_age_s", "0,0.0,12.25,0.004"]
    counters = tmp_path / "agent1_inputs.json"
    append_counters(counters, {"received": {2: 5}})
    append_counters(counters, {"received": {2: 7}}, append=True)
    assert json.loads(counters.read_text()) == [{"received": {"2": 5}}, {"received": {"2": 7}}]
    append_counters(counters, {"reengagements": 0})
    assert json.loads(counters.read_text()) == [{"reengagements": 0}]
