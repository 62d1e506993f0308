"""A Monte Carlo study's speed: 1000 runs of `paper` from perturbed initial states, on this
machine's cores, as `formation montecarlo paper --runs 1000` runs them (bridge/runs/montecarlo.py).

    python benchmarks/bench_montecarlo.py [--runs 1000] [--jobs J] [--json FILE] [--figures DIR]

Prints the kernels' load time (before the runs fan out), the wall time of the runs, runs per
second, the runs' CPU time (and so the wall time on idle cores: a shared machine's wall time
depends on its load) and the study's distribution (the `--json` keys of the command). --json FILE also writes
these figures with the command, date, commit and machine (benchmarks/results_data.py), for
docs/results/; --figures DIR writes the histogram and the CDF there. The issue's target: 1000
runs under 120 s (stretch 60 s).
"""
from __future__ import annotations

import argparse
import resource
import tempfile
import time

from results_data import Provenance

from bridge.runs.montecarlo import StudySpec, default_jobs, load_study_kernels, run_study
from bridge.runs.montecarlo_stats import PERCENTILES, study_summary
from bridge.runs.plots import write_montecarlo_plots
from sim.perturbation import Spread

# The study benchmarked: the spreads of docs/guide/montecarlo.md's example.
SPREAD = Spread(position_m=0.5, velocity_mps=0.2, observer_m=0.5)
SEED = 1
TARGET_S = 120.0  # issue 26: 1000 runs of paper under this, here
STRETCH_S = 60.0


def _cpu_s() -> float:
    """CPU seconds of this process and of its children that have ended (the study's workers)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=1000)
    ap.add_argument("--jobs", type=int, default=None, help="worker processes (default: the cores)")
    ap.add_argument("--json", metavar="FILE", help="also write the figures to FILE (JSON, for docs/results/)")
    ap.add_argument("--figures", metavar="DIR", help="write montecarlo_histogram.png and montecarlo_cdf.png to DIR")
    args = ap.parse_args()
    prov = Provenance()
    spec = StudySpec("paper", args.runs, SPREAD, SEED)
    jobs = args.jobs or default_jobs()
    t0 = time.perf_counter()
    load_study_kernels(spec)  # what run_study does first, here apart so that the CPU time below is the runs'
    compile_s = time.perf_counter() - t0
    cpu0 = _cpu_s()
    result = run_study(spec, jobs)
    cpu_s = _cpu_s() - cpu0  # the runs' CPU time, in every worker (the pool is shut down: they are reaped)
    idle_s = cpu_s / jobs  # the wall time the same work takes on idle cores
    summary = study_summary(result.rows)
    rate = args.runs / result.wall_s
    per_1000_s = result.wall_s * 1000 / args.runs  # the target is for 1000 runs
    verdict = "stretch met" if per_1000_s < STRETCH_S else "target met" if per_1000_s < TARGET_S else "target MISSED"
    print(f"kernels loaded in {compile_s:.2f} s, before the runs")
    print(f"{args.runs} runs of paper on {jobs} jobs: wall_s {result.wall_s:.2f}, {rate:.2f} runs/s "
          f"(1000 runs: {per_1000_s:.1f} s; target {TARGET_S:g} s, stretch {STRETCH_S:g} s: {verdict})")
    print(f"CPU time of the runs {cpu_s:.1f} s ({1e3 * cpu_s / args.runs:.0f} ms a run): on {jobs} idle cores "
          f"{idle_s:.1f} s (1000 runs: {idle_s * 1000 / args.runs:.1f} s)")
    table = [["observer settling, s", *(summary["observer_settling_s"][n] for n, _ in PERCENTILES)],
             ["formation settling, s", *(summary["formation_settling_s"][n] for n, _ in PERCENTILES)]]
    print(f"{'':24}" + "".join(f"{n:>9}" for n, _ in PERCENTILES))
    for row in table:
        print(f"{row[0]:24}" + "".join("    never" if v is None else f"{v:9.3f}" for v in row[1:]))
    print(f"never settled {summary['never_settled']}, bound (15) holds in {100 * summary['bound_15_holds_fraction']:.1f}%"
          f", worst seed {summary['worst_seed']} (run {summary['worst_index']})")
    figures = write_montecarlo_plots(result.rows, args.figures or tempfile.mkdtemp(prefix="bench-montecarlo-"),
                                     f"paper, {args.runs} runs")
    print("figures: " + ", ".join(str(p) for p in figures))
    if args.json:
        tables = [
            {"name": "speed", "title": f"formation montecarlo paper --runs {args.runs}: the study's wall time",
             "columns": ["runs", "jobs", "kernels load s", "wall s", "runs / s", "CPU s of the runs",
                         "wall s on idle cores (CPU s / jobs)"],
             "rows": [[args.runs, jobs, compile_s, result.wall_s, rate, cpu_s, idle_s]],
             "formats": {"kernels load s": ".2f", "wall s": ".1f", "runs / s": ".1f", "CPU s of the runs": ".1f",
                         "wall s on idle cores (CPU s / jobs)": ".1f"}},
            {"name": "distribution", "title": f"Settling times over the runs (spread position {SPREAD.position_m:g} m, "
                                              f"velocity {SPREAD.velocity_mps:g} m/s, observer {SPREAD.observer_m:g} m; "
                                              f"seed {SEED})",
             "columns": ["settling time", *(n for n, _ in PERCENTILES)], "rows": table, "null": "never",
             "formats": {n: ".3f" for n, _ in PERCENTILES}},
        ]
        prov.write(args.json, tables, runs=args.runs, jobs=jobs, wall_s=result.wall_s, runs_per_s=rate, cpu_s=cpu_s,
                   compile_s=compile_s, summary=summary,
                   spread={"position_m": SPREAD.position_m, "velocity_mps": SPREAD.velocity_mps,
                           "observer_m": SPREAD.observer_m}, seed=SEED)


if __name__ == "__main__":
    main()
