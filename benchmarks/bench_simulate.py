"""Sim seconds per wall second of the reference simulator (one core).

    python benchmarks/bench_simulate.py [--repeat 3] [--json FILE]

Prints the median over repeats for `paper` (both profiles, default rates) and for 10 and 30
followers on generated connected topologies, and the split between inner and outer loop.
--json FILE also writes these figures, with the command, date, commit and machine
(benchmarks/results_data.py), for docs/results/performance.md.
"""
from __future__ import annotations

import argparse
import statistics
import time
import timeit

import numpy as np
from results_data import Provenance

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
    ap.add_argument("--json", metavar="FILE", help="also write the figures to FILE (JSON, for docs/results/)")
    args = ap.parse_args()
    prov = Provenance()
    rates: list[list] = []  # [case, sim s / wall s]
    paper = load_scenario("paper")
    t0 = time.perf_counter()
    ReferenceSimulator(paper).run(0.01)
    first_s = time.perf_counter() - t0
    print(f"first step in this process (numba loads, or on a new machine compiles, the kernels): "
          f"{first_s:.2f} s")
    print(f"reference simulator, inner {paper.inner_rate_hz:g} Hz, outer {paper.outer_rate_hz:g} Hz, median of {args.repeat}")
    print(f"{'case':32} {'sim s / wall s':>15}")
    for profile in ("ideal", "realistic"):
        rates.append([f"paper, {profile}", rate(paper.with_overrides(profile=profile), 5.0, args.repeat)])
        print(f"{rates[-1][0]:32} {rates[-1][1]:15.1f}")
    rates.append(["paper, ideal, outer 100 Hz", rate(paper.with_overrides(outer_rate_hz=100.0), 5.0, args.repeat)])
    print(f"{rates[-1][0]:32} {rates[-1][1]:15.1f}")
    rng = np.random.default_rng(7)
    for n in (10, 30):
        s = generated_scenario(n, rng, paper).with_overrides(profile="realistic")
        rates.append([f"{n} followers, realistic", rate(s, 1.0, args.repeat)])
        print(f"{rates[-1][0]:32} {rates[-1][1]:15.1f}")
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
    if args.json:
        tables = [
            {"name": "rates", "title": f"The reference simulator, sim s per wall s (median of {args.repeat}; inner "
                                       f"{paper.inner_rate_hz:g} Hz, outer {paper.outer_rate_hz:g} Hz unless said)",
             "columns": ["case", "sim s / wall s"], "rows": rates, "formats": {"sim s / wall s": ".1f"}},
            {"name": "steps", "title": "What one step costs",
             "columns": ["piece", "us"], "formats": {"us": ".2f"},
             "rows": [["one inner step, one vehicle (RK4, (36)-(38), differentiator)", inner_us],
                      [f"one call of {n} inner steps", call_us],
                      ["one outer step, one follower (observer, (19)-(21), limits, (34), message)", outer_us],
                      ["of which the compiled outer_step_kernel", kernel_us]]},
        ]
        prov.write(args.json, tables, repeat=args.repeat, first_step_s=first_s,
                   rates={case: r for case, r in rates}, inner_step_us=inner_us, inner_call_us=call_us,
                   outer_step_us=outer_us, outer_kernel_us=kernel_us, cores_wall_per_sim_s=per_sim_s)


if __name__ == "__main__":
    main()
