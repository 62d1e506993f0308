"""Sim seconds per wall second of the reference simulator (one core).

    python benchmarks/bench_simulate.py [--repeat 3]

Prints the median over repeats for `paper` (both profiles, default rates) and for 10 and 30
followers on generated connected topologies, and the split between inner and outer loop.
"""
from __future__ import annotations

import argparse
import statistics
import time
import timeit

import numpy as np

from agents.follower_kernel import outer_step_kernel
from bridge.scenario.reader import load_scenario
from sim.generator import SwarmRequest, generate
from sim.reference import ReferenceSimulator
from sim.scenario import Scenario


def generated_scenario(n_followers: int, rng: np.random.Generator, base: Scenario) -> Scenario:
    """n followers on a circle around the leader (`formation scenario new --followers N`: knn:2,
    one in five hearing the leader, the exchange chosen for the graph), seeded from rng."""
    req = SwarmRequest(n_followers, seed=int(rng.integers(2**31)), name=f"generated-{n_followers}")
    return generate(base, req)[0]


def rate(scenario, duration_s: float, repeat: int) -> float:
    ReferenceSimulator(scenario).run(0.1)  # compiled kernels loaded (once per process: see main)
    walls = []
    for _ in range(repeat):
        sim = ReferenceSimulator(scenario)
        t0 = time.perf_counter()
        sim.run(duration_s)
        walls.append(time.perf_counter() - t0)
    return duration_s / statistics.median(walls)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    paper = load_scenario("paper")
    t0 = time.perf_counter()
    ReferenceSimulator(paper).run(0.01)
    print(f"first step in this process (numba loads, or on a new machine compiles, the kernels): "
          f"{time.perf_counter() - t0:.2f} s")
    print(f"reference simulator, inner {paper.inner_rate_hz:g} Hz, outer {paper.outer_rate_hz:g} Hz, median of {args.repeat}")
    print(f"{'case':32} {'sim s / wall s':>15}")
    for profile in ("ideal", "realistic"):
        print(f"{'paper, ' + profile:32} {rate(paper.with_overrides(profile=profile), 5.0, args.repeat):15.1f}")
    print(f"{'paper, ideal, outer 100 Hz':32} {rate(paper.with_overrides(outer_rate_hz=100.0), 5.0, args.repeat):15.1f}")
    rng = np.random.default_rng(7)
    for n in (10, 30):
        s = generated_scenario(n, rng, paper).with_overrides(profile="realistic")
        print(f"{f'{n} followers, realistic':32} {rate(s, 1.0, args.repeat):15.1f}")
    # Where the time goes: inner steps (compiled, called once per outer period) and outer
    # steps (compiled kernel plus the Python around it: messages, the core's arrays).
    sim = ReferenceSimulator(paper)
    sim.run(0.1)  # compiled kernels loaded
    loop = sim.inner[1]
    t0 = time.perf_counter()
    loop.advance(50000)
    inner_us = (time.perf_counter() - t0) / 50000 * 1e6
    n = paper.inner_steps_per_outer
    call_us = timeit.timeit(lambda: loop.advance(n), number=20000) / 20000 * 1e6
    core = sim.followers[1]
    inbox = {0: sim.leader.message(0, 0.0), **{c.label: c.initial_message(0.0, np.zeros(3), np.zeros(3))
                                               for c in sim.followers}}
    x = loop.state_vector
    # as the reference simulator calls it (the controller interface, agents/controller.py)
    outer_us = timeit.timeit(lambda: core.outer_step(0, 0.0, x[0:3], x[3:6], x[6:9], inbox), number=20000) / 20000 * 1e6
    kernel_args = (core._c, core._nbc, core._state, core._rows, 0.0, np.array(x[0:3]), np.array(x[3:6]), float(x[7]),
                   core._plans, core._memory, core._pipe)
    kernel_us = statistics.median(min(timeit.repeat(lambda: outer_step_kernel(*kernel_args), number=20000, repeat=5))
                                  / 20000 * 1e6 for _ in range(5))
    per_sim_s = paper.outer_rate_hz * len(paper.followers) * (call_us + outer_us) * 1e-6
    print(f"\none inner step (RK4 + (36)-(38) + differentiator), one vehicle: {inner_us:.2f} us; "
          f"one call of {n} steps: {call_us:.1f} us")
    print(f"one outer step (observer, (19)-(21), limits, (34), message), one follower: {outer_us:.1f} us, "
          f"of which the compiled outer_step_kernel {kernel_us:.2f} us")
    print(f"the cores alone, paper: {per_sim_s:.3f} s of wall per sim second (limit {1 / per_sim_s:.0f}x real time); "
          f"the rest is the simulator's own loop (recording, the leader's messages)")


if __name__ == "__main__":
    main()
