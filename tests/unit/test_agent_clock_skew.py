"""A real-time agent refuses to engage when its clock is off the router's beyond the bound
(bridge/nodes/agent.py; docs/design/time.md), checked without a session."""
from __future__ import annotations

import pytest

from bridge.scenario.reader import load_scenario


def test_an_agent_refuses_to_engage_when_its_clock_is_off_beyond_the_bound():
    from bridge.nodes.agent import Agent, AgentError, AgentOptions

    class Feed:
        clock_offset_s = 0.025

    paper = load_scenario("paper")
    agent = Agent(paper, 0, Feed(), None, AgentOptions(lockstep=False, duration_s=1.0, max_clock_skew_s=0.01))
    with pytest.raises(AgentError, match=r"\+25.0 ms off the Zenoh router's \(bound 10 ms\).*lockstep"):
        agent._check_clock_skew()
    Feed.clock_offset_s = -0.004
    agent._check_clock_skew()  # inside the bound
    Feed.clock_offset_s = 5.0
    Agent(paper, 0, Feed(), None, AgentOptions(lockstep=False, duration_s=1.0, max_clock_skew_s=0.0))._check_clock_skew()
