"""Settling of generated swarms in the reference simulator (against the targets of docs/results/performance.md), and what
the gain rule, the exchange and the leader links change. Deterministic: the figures do not
depend on the machine.

    python benchmarks/bench_generated.py [--quick]

Each row: the scenario (a built-in from `formation scenario new`, or one made here the same
way), what was varied, the observer's exchange, the gain rule's degree_cap, the worst
follower's observer and formation settling times (docs/design/departures.md item 7: last time a position error
component is outside 1 cm; inf: still outside at the end), the largest final |e_i|, and the
target where there is one. Realistic profile, the paper's gains, 20 s.
--quick: the three targets only.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np

from bridge.runs.report import settling_time
from bridge.scenario.reader import load_scenario
from sim.generator import SwarmRequest, generate
from sim.reference import ReferenceSimulator

PAPER = load_scenario("paper")


def made(n, topology="knn:2", **kw):
    return generate(PAPER, SwarmRequest(n, topology=topology, **kw))[0]


def with_position(s, **kw):
    return dataclasses.replace(s, position=dataclasses.replace(s.position, **kw))


def cases(quick: bool):
    swarm16, swarm50, complete16 = (load_scenario(n) for n in ("swarm16", "swarm50", "complete16"))
    rows = [("swarm16", "", swarm16, 10.0), ("swarm50", "", swarm50, 15.0), ("complete16", "degree 15", complete16, 15.0)]
    if quick:
        return rows
    return rows + [
        ("complete16", "gain rule off", with_position(complete16, degree_cap=math.inf), None),
        ("complete16", "rule off, k1 = k2 = 3 everywhere", with_position(complete16, degree_cap=math.inf, k1=3.0, k2=3.0),
         None),
        ("complete16", "degree_cap 5", with_position(complete16, degree_cap=5.0), None),
        ("complete16", "degree_cap 6", with_position(complete16, degree_cap=6.0), None),
        ("complete16", "pipelined exchange", complete16.with_overrides(exchange="pipelined"), None),
        ("swarm16", "jacobi exchange", swarm16.with_overrides(exchange="jacobi"), None),
        ("knn:6, 16", "", made(16, "knn:6"), None),
        ("knn:6, 16", "gain rule off", with_position(made(16, "knn:6"), degree_cap=math.inf), None),
        ("swarm50", "5 hear the leader", made(50, leader_links=5), None),
        ("grid 50, knn:4", "", made(50, "knn:4", shape="grid"), None),
        ("tree 50", "", made(50, "tree"), None),
        ("random 50", "", made(50, "random"), None),
        ("complete 50", "", made(50, "complete"), None),
        ("complete 50", "pipelined exchange", made(50, "complete", exchange="pipelined"), None),
    ]


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="the three targets only")
    args = ap.parse_args()
    print("reference simulator, realistic profile, 20 s; settling in s (inf: never inside 1 cm), final max |e_i| in m")
    print(f"{'scenario':16} {'varied':34} {'exchange':>9} {'cap':>4} {'observer':>9} {'formation':>10} "
          f"{'final':>8} {'target':>7} {'met':>4} {'wall s':>7}")
    for name, varied, s, target in cases(args.quick):
        s = s.with_overrides(profile="realistic")
        wall0 = time.perf_counter()
        rec = ReferenceSimulator(s).run()
        wall = time.perf_counter() - wall0
        t = rec.t_s

        def worst(err):
            return max(settling_time(t, err[:, i, a], s.tolerance_m) for i in range(err.shape[1]) for a in range(3))
        obs, form = worst(rec.observer_error_m), worst(rec.formation_error_m)
        final = float(np.linalg.norm(rec.formation_error_m[-1], axis=1).max())
        met = "" if target is None else ("yes" if form <= target else "NO")
        cap = f"{s.position.degree_cap:g}" if math.isfinite(s.position.degree_cap) else "off"
        print(f"{name:16} {varied:34} {s.exchange.kind:>9} {cap:>4} {obs:9.2f} {form:10.2f} {final:8.1e} "
              f"{'' if target is None else f'{target:g}':>7} {met:>4} {wall:7.1f}", flush=True)


if __name__ == "__main__":
    main()
