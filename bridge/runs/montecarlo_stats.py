"""A Monte Carlo study's numbers: each run reduced to its metrics (from the summary `formation
simulate` reports, bridge/runs/report.py ``summarize``), the distribution over the runs, the
worst run, and the per-run table ``runs.csv``.

A run's observer settling time is its worst follower's worst axis against ``tolerance_m`` (Table
5); its formation settling time the worst follower's worst position axis against the settling
band (``settling_band_m``: the tolerance, or the noise floor under sensor noise), as the
robustness table reads it. A run that never settles has the time ``inf``. Bound (15) holds in a
run when every follower's observer settles, on every axis, within its bound (the check `formation
simulate` prints).
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

# The distribution's figures: name -> percentile. A percentile is a run's own value (the
# inverted CDF: the smallest time within which at least that share of the runs settled), so a
# run that never settles makes the figures above its rank inf (JSON null), not an interpolation.
PERCENTILES = (("min", 0.0), ("median", 50.0), ("p95", 95.0), ("p99", 99.0), ("max", 100.0))
BOUND_SLACK_S = 1e-9  # a settling time within this of bound (15) is within it (as format_report checks)
# Per-run metrics, in runs.csv's order after the run's index, seed and perturbation.
METRICS = ("observer_settling_s", "formation_settling_s", "never_settled", "bound_15_s", "bound_15_holds",
           "final_position_error_m", "steady_max_m", "steady_rms_m", "wall_s", "error")
AXES = ("x", "y", "z")
PERTURBATION_PARTS = (("dp", "position_m"), ("dv", "velocity_mps"), ("dobs", "observer_m"))


def _time(value) -> float:
    """A settling time as the summary gives it (None: never) as a float (inf: never)."""
    return math.inf if value is None else float(value)


def _worst(per_follower: dict) -> float:
    """The largest of a summary's per-follower values (None: no data, NaN)."""
    values = [math.nan if v is None else float(v) for v in per_follower.values()]
    return max(values) if values else math.nan


def run_metrics(summary: dict, bound_s: dict) -> dict:
    """One run's metrics from its summary (bridge/runs/report.py ``summarize``) and bound (15)
    per follower (label -> s; `formation simulate --json`'s ``bounds.observer_s``)."""
    observer = {k: [_time(v) for v in vals] for k, vals in summary["observer_settling_s"].items()}
    formation = [_time(v) for vals in summary["formation_band_settling_s"].values() for v in vals]
    observer_s = max(v for vals in observer.values() for v in vals)
    formation_s = max(formation)
    bounds = {k: _time(v) for k, v in bound_s.items()}
    holds = all(v <= bounds[k] + BOUND_SLACK_S for k, vals in observer.items() for v in vals)
    return {"observer_settling_s": observer_s, "formation_settling_s": formation_s,
            "never_settled": not (math.isfinite(observer_s) and math.isfinite(formation_s)),
            "bound_15_s": max(bounds.values()), "bound_15_holds": holds,
            "final_position_error_m": _worst(summary["final_position_error_m"]),
            "steady_max_m": _worst(summary["steady_max_m"]), "steady_rms_m": _worst(summary["steady_rms_m"])}


def perturbation_columns(perturbation) -> dict:
    """The drawn perturbation (sim/perturbation.py ``Perturbation``) as runs.csv columns:
    dp_<label>_<axis> (m), dv_... (m/s), dobs_... (m)."""
    out = {}
    for prefix, name in PERTURBATION_PARTS:
        values = getattr(perturbation, name)
        for n, label in enumerate(perturbation.labels):
            for a, axis in enumerate(AXES):
                out[f"{prefix}_{label}_{axis}"] = float(values[n, a])
    return out


def distribution(values) -> dict:
    """min, median, p95, p99, max of the values (inf: never settled); an empty list gives None."""
    v = np.asarray(list(values), dtype=float)
    if v.size == 0:
        return {name: None for name, _ in PERCENTILES}
    return {name: float(np.percentile(v, q, method="inverted_cdf")) for name, q in PERCENTILES}


def worst_row(rows: list[dict]) -> dict | None:
    """The run that settles last: the largest formation settling time, then observer settling
    time, then final error (a run that never settles is worse than any that does); the first
    such run on a tie. None if no run completed."""
    done = [r for r in rows if not r.get("error")]
    if not done:
        return None

    def badness(r):
        err = r["final_position_error_m"]
        return (r["formation_settling_s"], r["observer_settling_s"], err if math.isfinite(err) else math.inf)
    return max(done, key=badness)


def study_summary(rows: list[dict]) -> dict:
    """The distribution over the runs (the ``--json`` keys of `formation montecarlo`), worst run's
    seed and index; times that are inf come out as None (JSON null: never)."""
    done = [r for r in rows if not r.get("error")]
    worst = worst_row(rows)
    return {
        "runs": len(rows),
        "never_settled": sum(bool(r["never_settled"]) for r in done),
        "observer_settling_s": _json(distribution(r["observer_settling_s"] for r in done)),
        "formation_settling_s": _json(distribution(r["formation_settling_s"] for r in done)),
        "final_position_error_m": _json(distribution(r["final_position_error_m"] for r in done)),
        "worst_seed": None if worst is None else worst["seed"],
        "worst_index": None if worst is None else worst["index"],
        "bound_15_holds_fraction": (sum(bool(r["bound_15_holds"]) for r in done) / len(done)) if done else None,
        "failed": len(rows) - len(done),
    }


def _json(d: dict) -> dict:
    return {k: (v if v is not None and math.isfinite(v) else None) for k, v in d.items()}


def csv_columns(rows: list[dict]) -> list[str]:
    """runs.csv's header: index, seed, the perturbation's columns, then METRICS."""
    drawn = [k for k in rows[0] if k.startswith(tuple(p + "_" for p, _ in PERTURBATION_PARTS))] if rows else []
    return ["index", "seed", *drawn, *METRICS]


def write_runs_csv(rows: list[dict], path: str | Path) -> Path:
    """One row per run, in index order; inf is written "inf", no value (a failed run's) empty."""
    path = Path(path)
    columns = csv_columns(rows)
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(columns)
        for r in sorted(rows, key=lambda r: r["index"]):
            w.writerow(["" if r.get(c) is None else _cell(r[c]) for c in columns])
    return path


def _cell(v) -> str:
    if isinstance(v, bool):
        return str(int(v))
    if isinstance(v, float):
        return repr(v)
    return str(v)


def read_runs_csv(path: str | Path) -> list[dict]:
    """runs.csv back as rows of floats (index, seed and the flags as ints; error as text)."""
    out = []
    with Path(path).open(newline="") as f:
        for rec in csv.DictReader(f):
            row = {}
            for k, v in rec.items():
                if k == "error":
                    row[k] = v or None
                elif k in ("index", "seed", "never_settled", "bound_15_holds"):
                    row[k] = int(v) if v else None
                else:
                    row[k] = float(v) if v else None
            out.append(row)
    return out
