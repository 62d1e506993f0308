"""Sim seconds per wall second of the reference simulator (one core).

    python benchmarks/bench_simulate.py [--repeat 3]

Prints the median over repeats for `paper` (both profiles, default rates) and for 10 and 30
followers on generated connected topologies, and the split between inner and outer loop.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import generated_scenario  # noqa: E402

from bridge.scenario import load_scenario  # noqa: E402
from sim.reference import ReferenceSimulator  # noqa: E402


def rate(scenario, duration_s: float, repeat: int) -> float:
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
    print(f"reference simulator, inner {paper.inner_rate_hz:g} Hz, outer {paper.outer_rate_hz:g} Hz, median of {args.repeat}")
    print(f"{'case':32} {'sim s / wall s':>15}")
    for profile in ("ideal", "realistic"):
        print(f"{'paper, ' + profile:32} {rate(paper.with_overrides(profile=profile), 5.0, args.repeat):15.1f}")
    print(f"{'paper, ideal, outer 100 Hz':32} {rate(paper.with_overrides(outer_rate_hz=100.0), 5.0, args.repeat):15.1f}")
    rng = np.random.default_rng(7)
    for n in (10, 30):
        s = generated_scenario(n, rng).with_overrides(profile="realistic")
        print(f"{f'{n} followers, realistic':32} {rate(s, 1.0, args.repeat):15.1f}")
    # Where the time goes: one inner step of one vehicle vs one outer step of one agent.
    sim = ReferenceSimulator(paper)
    loop = sim.inner[1]
    t0 = time.perf_counter()
    loop.advance(5000)
    inner_us = (time.perf_counter() - t0) / 5000 * 1e6
    print(f"\none inner step (RK4 + (36)-(38) + differentiator), one vehicle: {inner_us:.1f} us")
    n_in = paper.inner_rate_hz * len(paper.followers)
    print(f"inner loop alone, paper: {n_in * inner_us * 1e-6:.2f} s of wall per sim second "
          f"(limit {1 / (n_in * inner_us * 1e-6):.0f}x real time)")


if __name__ == "__main__":
    main()
