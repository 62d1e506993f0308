"""Observer, formation and attitude settling against the outer-loop rate (the exchange period).

    python benchmarks/bench_outer_rate.py [--profile ideal] [--exchange jacobi,pipelined] [--json FILE]

With the default ("jacobi") exchange the distributed observer holds its neighbours' estimate
rates from the previous outer step, so its settling depends on the outer rate; the paper's
figures assume continuous exchange. This table chose `paper`'s outer_rate_hz (the lowest rate
meeting 0.6 s and the (15) bound). The "pipelined" exchange (agents/observer.py) meets 0.6 s
at every rate; the attitude errors (sampled at the outer steps against a setpoint held for an
outer period) settle into the 0.01 rad band only from about 200 Hz either way.
--json FILE also writes the table, with the command, date, commit and machine
(benchmarks/results_data.py), for docs/results/fidelity.md (deterministic: no machine in it).
"""
from __future__ import annotations

import argparse

import numpy as np
from results_data import Provenance, finite

from agents.bounds import observer_bounds_s
from bridge.runs.report import settling_time
from bridge.scenario.reader import load_scenario
from sim.reference import ReferenceSimulator


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--profile", default="ideal")
    ap.add_argument("--rates", default="50,100,200,250,500,1000")
    ap.add_argument("--exchange", default="jacobi,pipelined")
    ap.add_argument("--json", metavar="FILE", help="also write the table to FILE (JSON, for docs/results/)")
    args = ap.parse_args()
    prov = Provenance()
    rows = []
    base = load_scenario("paper").with_overrides(profile=args.profile)
    est0 = np.array([f.observer_p0_m for f in base.followers])
    p0 = base.leader.initial.p_enu_m
    bound = max(observer_bounds_s(base.graph, est0[:, a], p0[a], base.observer.eta[a], base.observer.alpha[a]).max()
                for a in range(3))
    print(f"paper, {args.profile} profile, inner {base.inner_rate_hz:g} Hz; observer bound (15): {bound:.3f} s; "
          f"settling times in s (inf: never inside the band), final formation error in m")
    print(f"{'outer Hz':>9} {'exchange':>10} {'observer':>9} {'formation':>10} {'attitude':>9} {'final':>9} "
          f"{'within (15)':>12}")
    for hz in (float(r) for r in args.rates.split(",")):
        for exchange in args.exchange.split(","):
            s = base.with_overrides(outer_rate_hz=hz, exchange=exchange)
            rec = ReferenceSimulator(s).run()
            t = rec.t_s

            def worst(err, tol):
                return max(settling_time(t, err[:, i, a], tol) for i in range(err.shape[1]) for a in range(3))
            obs = worst(rec.observer_error_m, s.tolerance_m)
            form = worst(rec.formation_error_m, s.tolerance_m)
            att = worst(rec.attitude_error_rad, s.tolerance_rad)
            final = float(np.linalg.norm(rec.formation_error_m[-1], axis=1).max())
            within = "yes" if obs <= bound else "no"
            print(f"{hz:9g} {exchange:>10} {_s(obs):>9} {_s(form):>10} {_s(att):>9} {final:9.1e} {within:>12}")
            rows.append([hz, exchange, finite(obs), finite(form), finite(att), finite(final), within])
    if args.json:
        columns = ["outer Hz", "exchange", "observer settles, s", "formation settles, s", "attitude settles, s",
                   "final formation error, m", "observer within (15)"]
        prov.write(args.json, [{"name": "outer-rate", "columns": columns, "rows": rows, "null": "never",
                                "title": f"paper, {args.profile} profile, inner {base.inner_rate_hz:g} Hz; "
                                         f"observer bound (15): {bound:.3f} s",
                                "formats": {"outer Hz": "g", "observer settles, s": ".3f",
                                            "formation settles, s": ".2f", "attitude settles, s": ".2f",
                                            "final formation error, m": ".1e"}}],
                   profile=args.profile, observer_bound_s=bound)


def _s(t) -> str:
    return f"{t:.3f}"


if __name__ == "__main__":
    main()
