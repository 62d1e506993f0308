"""Shared by the benchmarks: scenario generators, the product's own (sim/generator.py, what
`formation scenario new` writes) and its file writer (bridge/scenario/reader.py); and a vehicle's
first estimate message, as its agent would publish it."""
from __future__ import annotations

import numpy as np

from agents.messages import EstimateMessage
from bridge.nodes.agent import build_core
from bridge.scenario.reader import load_scenario
from bridge.scenario.reader import scenario_toml as _scenario_toml
from sim.generator import SwarmRequest, generate
from sim.scenario import Scenario


def generated_scenario(n_followers: int, rng: np.random.Generator, base: Scenario | None = None) -> Scenario:
    """n followers on a circle around the leader (`formation scenario new --followers N`: knn:2,
    one in five hearing the leader, the exchange chosen for the graph), seeded from rng."""
    req = SwarmRequest(n_followers, seed=int(rng.integers(2**31)), name=f"generated-{n_followers}")
    return generate(base or load_scenario("paper"), req)[0]


def scenario_toml(s: Scenario) -> str:
    """A scenario file for a generated scenario (the processes of `formation run` load theirs
    from a file)."""
    return _scenario_toml(s)



def first_message(s: Scenario, label: int) -> EstimateMessage:
    """What agent ``label`` publishes first: the leader its step 0, a follower its initial
    estimate from its start state (the size and plan of every message it sends after)."""
    core = build_core(s, label)
    if label == 0:
        return core.message(0, 0.0)
    start = s.vehicle(label).initial
    return core.initial_message(0.0, start.p_enu_m, start.v_enu_mps)
