"""The robustness table: `paper` on the realistic profile under disturbances, in the reference
simulator (deterministic: the figures do not depend on the machine).

    python benchmarks/robustness_table.py [--duration S] [--seed N] [--no-sweeps] [--no-scaling] [--json FILE]

1. The robustness table of docs/results/robustness.md (bridge/runs/conditions.py ROBUSTNESS_TABLE): per condition the formation's
   settling time into the settling band (the tolerance, or 3 sigma of the position noise), the
   attitude's into 0.01 rad, the steady RMS and max of |e_i| (the worst follower, after settling
   or over the last quarter of the run), the longest saturated time, and the verdict (settles /
   forms: every steady error below 10% of the smallest offset / does not form).
2. The sweeps (bridge/runs/conditions.py SWEEPS): where the formation stops forming.
3. What the finite-time claim becomes: how the steady error scales with the disturbance.
   A constant disturbance d (mass: g (m/m_model - 1); wind: k w / m) leaves an offset that
   solves sum_j a_ij k1 sig^a1(e_i - e_j) = d, i.e. |e| ~ d^(1/a1), measured for a1 = 0.5,
   0.7 (the paper) and 0.9; the rotor lag and the noise leave no equilibrium at all: the
   amplitude of the attitude limit cycle and the steady band against tau and sigma.

--json FILE also writes every table printed, with the command, date, commit and machine
(benchmarks/results_data.py), for docs/results/robustness.md.
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import time

import numpy as np

from agents.position import PositionGains
from bridge.runs.conditions import ROBUSTNESS_TABLE, SWEEPS, Condition, forms_limit_m, verdict
from bridge.runs.report import summarize
from bridge.scenario.reader import load_scenario
from sim.reference import ReferenceSimulator
from results_data import Provenance, finite

# print_table's columns, in short (the page explains them), the band in the condition where it is not
# the tolerance: a table narrow enough for the page
COLUMNS = ["condition", "formation s", "attitude s", "RMS m", "max m", "saturated s", "verdict"]
FORMATS = {"formation s": ".2f", "attitude s": ".2f", "RMS m": ".3g", "max m": ".3g", "saturated s": ".2f"}


def table_json(name: str, rows: list[dict], title: str, tolerance_m: float) -> dict:
    """The rows of print_table as a table of docs/hooks/results_tables.py ('never': null)."""
    def label(r: dict) -> str:
        return r["label"] if r["band_m"] <= tolerance_m else f"{r['label']} (band {r['band_m']:.3g} m)"
    return {"name": name, "title": title, "columns": COLUMNS, "formats": FORMATS, "null": "never",
            "rows": [[label(r), finite(r["settle_s"]), finite(r["attitude_s"]), finite(r["rms_m"]),
                      finite(r["max_m"]), r["saturated_s"], r["verdict"]] for r in rows]}


def run(condition: Condition, base, position: PositionGains | None = None):
    s = condition.apply(base)
    if position is not None:
        s = dataclasses.replace(s, position=position)
    with np.errstate(all="ignore"):  # a run that blows up is a result ("does not form"), not an error
        rec = ReferenceSimulator(s).run()
        summary = summarize(rec, 0.0, with_bounds=False)
    return s, rec, summary


def worst(values) -> float:
    vals = [math.inf if v is None else v for v in values]
    return max(vals) if vals else math.nan


def row(condition: Condition, base) -> dict:
    s, rec, d = run(condition, base)
    band_s = worst(v for vals in d["formation_band_settling_s"].values() for v in vals)
    att_s = worst(v for vals in d["formation_settling_s"].values() for v in vals[3:])
    return {"label": condition.label, "band_m": d["settling_band_m"], "settle_s": band_s, "attitude_s": att_s,
            "rms_m": max(d["steady_rms_m"].values()), "max_m": max(d["steady_max_m"].values()),
            "saturated_s": max(d["saturated_s"].values()), "verdict": verdict(d, s), "record": rec}


def _s(x: float) -> str:
    return "never" if not math.isfinite(x) else f"{x:.2f}"


def print_table(rows: list[dict], title: str) -> None:
    print(f"\n{title}")
    print("| condition | band, m | formation settles, s | attitude settles, s | steady RMS, m | steady max, m "
          "| saturated, s | verdict |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    for r in rows:
        print(f"| {r['label']} | {r['band_m']:.3g} | {_s(r['settle_s'])} | {_s(r['attitude_s'])} | {r['rms_m']:.3g} "
              f"| {r['max_m']:.3g} | {r['saturated_s']:.2f} | {r['verdict']} |")


def sweeps(base) -> list[dict]:
    print(f"\nWhere the formation stops forming ('forms': every steady |e_i| below {forms_limit_m(base):g} m)")
    out = []
    for name, conditions in SWEEPS.items():
        rows = [row(c, base) for c in conditions]
        first = next((r["label"] for r in rows if r["verdict"] == "does not form"), None)
        print_table(rows, f"{name}: stops forming at {first or 'none of these'}")
        out.append(table_json(f"sweep-{name.replace(', ', '-').replace(' ', '-')}", rows, f"Sweep: {name}",
                              base.tolerance_m))
    return out


def scaling(base, g: float, drag_per_s: float) -> list[dict]:
    print("\nWhat the finite-time claim becomes: the steady offset against a constant disturbance d (follower 1: "
          "its mean error along d over the last quarter, less the undisturbed run's; exponent: the slope of log e "
          "against log d, least squares)")
    print("| disturbance | alpha1 | d, m/s^2 | offset e, m | exponent | 1/alpha1 |")
    print("| --- | ---: | --- | --- | ---: | ---: |")
    cases = (("mass ratio", "mass_ratio", (1.05, 1.1, 1.2), lambda r: g * (r - 1.0), 2),
             ("constant wind", "wind_mps", (2.0, 4.0, 8.0), lambda w: drag_per_s * w, 0))
    offsets, limit_cycles = [], []
    for alpha in (0.5, 0.7, 0.9):
        gains = dataclasses.replace(base.position, alpha1=alpha)
        _, rec0, _ = run(Condition("nominal", "nominal"), base, gains)
        tail = rec0.t_s >= 0.75 * rec0.t_s[-1]
        for text, key, values, dist, axis in cases:
            e0 = rec0.formation_error_m[tail, 0, axis].mean()
            ds, es = [], []
            for v in values:
                _, rec, _ = run(Condition("scaling", text, {key: v}), base, gains)
                ds.append(dist(v))
                es.append(abs(float(rec.formation_error_m[tail, 0, axis].mean() - e0)))
            slope = float(np.polyfit(np.log(ds), np.log(es), 1)[0])
            offsets.append([f"{text} {' / '.join(f'{v:g}' for v in values)}", alpha,
                            " / ".join(f"{d:.3g}" for d in ds), " / ".join(f"{e:.3g}" for e in es), slope, 1 / alpha])
            print(f"| {text} {' / '.join(f'{v:g}' for v in values)} | {alpha:g} | {' / '.join(f'{d:.3g}' for d in ds)} "
                  f"| {' / '.join(f'{e:.3g}' for e in es)} | {slope:.2f} | {1 / alpha:.2f} |")
    print("\nNo equilibrium: amplitude against the rotor lag tau and the noise sigma (paper gains)")
    print("| disturbance | attitude error amplitude, rad (follower 1, last quarter) | steady max |e|, m | steady RMS, m |")
    print("| --- | ---: | ---: | ---: |")
    for cond in [Condition(f"lag-{t:g}", f"lag {t:g} ms", {"thrust_lag_ms": t}) for t in (0.5, 1.0, 2.0, 5.0, 20.0)] + \
                [Condition(f"noise-{n:g}", f"noise {n:g} m", {"pos_noise_m": n}) for n in (0.001, 0.003, 0.01, 0.03)]:
        _, rec, d = run(cond, base)
        tail = rec.t_s >= 0.75 * rec.t_s[-1]
        amp = float(np.abs(rec.attitude_error_rad[tail, 0]).max())
        print(f"| {cond.label} | {amp:.3g} | {max(d['steady_max_m'].values()):.3g} | {max(d['steady_rms_m'].values()):.3g} |")
        limit_cycles.append([cond.label, amp, finite(max(d["steady_max_m"].values())),
                             finite(max(d["steady_rms_m"].values()))])
    return [{"name": "scaling", "title": "The steady offset against a constant disturbance d (follower 1; exponent: "
                                         "the slope of log e against log d)",
             "columns": ["disturbance", "alpha1", "d, m/s^2", "offset e, m", "exponent", "1/alpha1"],
             "formats": {"alpha1": "g", "exponent": ".2f", "1/alpha1": ".2f"}, "rows": offsets},
            {"name": "no-equilibrium", "title": "No equilibrium: amplitude against the rotor lag and the noise "
                                                "(paper gains)",
             "columns": ["disturbance", "attitude error amplitude, rad", "steady max |e|, m", "steady RMS, m"],
             "formats": {"attitude error amplitude, rad": ".3g", "steady max |e|, m": ".3g", "steady RMS, m": ".3g"},
             "rows": limit_cycles}]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's 20 s)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the turbulence and the noise")
    ap.add_argument("--no-sweeps", action="store_true")
    ap.add_argument("--no-scaling", action="store_true")
    ap.add_argument("--json", metavar="FILE", help="also write the tables to FILE (JSON, for docs/results/)")
    args = ap.parse_args()
    prov = Provenance()
    base = load_scenario("paper").with_overrides(profile="realistic", duration_s=args.duration, seed=args.seed)
    t0 = time.perf_counter()
    print(f"paper, realistic profile, {base.duration_s:g} s, seed {args.seed}, reference simulator; worst follower "
          f"in each column; 'never': not inside the band at the end of the run")
    rows = [row(c, base) for c in ROBUSTNESS_TABLE]
    print_table(rows, "The robustness table")
    tables = [table_json("table", rows, f"paper, realistic profile, {base.duration_s:g} s, seed {args.seed}",
                         base.tolerance_m)]
    if not args.no_sweeps:
        tables += sweeps(base)
    if not args.no_scaling:
        f = base.followers[0].nominal
        tables += scaling(base, f.gravity_mps2, f.drag_per_s[0])
    print(f"\n({time.perf_counter() - t0:.0f} s)")
    if args.json:
        prov.write(args.json, tables, duration_s=base.duration_s, seed=args.seed,
                   forms_limit_m=forms_limit_m(base), wall_s=time.perf_counter() - t0)


if __name__ == "__main__":
    main()
