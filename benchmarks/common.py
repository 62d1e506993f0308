"""Shared by the benchmarks: scenario generators, the product's own (sim/generator.py, what
`formation scenario new` writes) and its file writer (bridge/scenario_file.py); and the
machine's CPU counters (how idle it was, how much its host took)."""
from __future__ import annotations

import numpy as np

from bridge.scenario_file import load_scenario
from bridge.scenario_file import scenario_toml as _scenario_toml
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


def machine_cpu_ticks() -> list[int]:
    """The machine's CPU time so far by state (user nice system idle iowait irq softirq steal),
    in clock ticks, from /proc/stat (zeros where it cannot be read)."""
    try:
        with open("/proc/stat") as f:
            return [int(x) for x in f.readline().split()[1:9]]
    except (OSError, ValueError):
        return [0] * 8


def machine_share_pct(before: list[int], after: list[int]) -> dict[str, float]:
    """Between two ``machine_cpu_ticks``: the share of the machine's CPU time its cores were idle
    and the share its host took from them ("steal": on a shared virtual machine every figure
    moves with it) [%]."""
    spent = [b - a for a, b in zip(before, after)]
    total = max(sum(spent), 1)
    return {"idle_pct": round(100 * spent[3] / total, 1), "steal_pct": round(100 * spent[7] / total, 1)}
