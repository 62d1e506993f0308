"""Observer and formation settling against the outer-loop rate (the exchange period).

    python benchmarks/bench_outer_rate.py [--profile ideal]

The distributed observer holds its neighbours' estimate rates from the previous outer step,
so its settling depends on the outer rate; the paper's figures assume continuous exchange.
This table chose `paper`'s outer_rate_hz (the lowest rate meeting 0.6 s and the (15) bound).
"""
from __future__ import annotations

import argparse

import numpy as np

from agents.bounds import observer_bounds_s
from bridge.report import settling_time
from bridge.scenario import load_scenario
from sim.reference import ReferenceSimulator


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", default="ideal")
    ap.add_argument("--rates", default="50,100,200,250,500,1000")
    args = ap.parse_args()
    base = load_scenario("paper").with_overrides(profile=args.profile)
    est0 = np.array([f.observer_p0_m for f in base.followers])
    p0 = base.leader.initial.p_enu_m
    bound = max(observer_bounds_s(base.graph, est0[:, a], p0[a], base.observer.eta[a], base.observer.alpha[a]).max()
                for a in range(3))
    print(f"paper, {args.profile} profile, inner {base.inner_rate_hz:g} Hz; observer bound (15): {bound:.3f} s")
    print(f"{'outer Hz':>9} {'observer s':>11} {'formation s':>12} {'final |e| m':>12} {'within (15)':>12}")
    for hz in (float(r) for r in args.rates.split(",")):
        s = base.with_overrides(outer_rate_hz=hz)
        rec = ReferenceSimulator(s).run()
        t = rec.t_s
        obs = max(settling_time(t, rec.observer_error_m[:, i, a], s.tolerance_m) for i in range(3) for a in range(3))
        form = max(settling_time(t, rec.formation_error_m[:, i, a], s.tolerance_m) for i in range(3) for a in range(3))
        final = float(np.linalg.norm(rec.formation_error_m[-1], axis=1).max())
        print(f"{hz:9g} {obs:11.3f} {form:12.3f} {final:12.2e} {'yes' if obs <= bound else 'no':>12}")


if __name__ == "__main__":
    main()
