"""Sample inputs for measurements: a vehicle's first estimate message, as its agent would
publish it (the size and plan of every message it sends after)."""
from __future__ import annotations

from agents.messages import EstimateMessage
from bridge.nodes.agent import build_core
from sim.scenario import Scenario


def first_message(s: Scenario, label: int) -> EstimateMessage:
    """What agent ``label`` publishes first: the leader its step 0, a follower its initial
    estimate from its start state (the size and plan of every message it sends after)."""
    core = build_core(s, label)
    if label == 0:
        return core.message(0, 0.0)
    start = s.vehicle(label).initial
    return core.initial_message(0.0, start.p_enu_m, start.v_enu_mps)
