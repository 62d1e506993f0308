"""`formation montecarlo` end to end: its JSON keys, runs.csv, the two figures, the same rows
whatever --jobs, and the worst run replayed alone by the `formation simulate` command it prints."""
from __future__ import annotations

import json
import math
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from bridge.runs.montecarlo_stats import METRICS, read_runs_csv, run_metrics
from bridge.scenario.reader import load_scenario

FORMATION = [sys.executable, "-m", "bridge.cli"]
STUDY = ["paper", "--runs", "5", "--duration", "9", "--spread-position-m", "0.2", "--spread-velocity-mps", "0.1",
         "--spread-observer-m", "0.3", "--seed", "5"]
KEYS = {"runs", "never_settled", "observer_settling_s", "formation_settling_s", "worst_seed", "bound_15_holds_fraction",
        "wall_s"}
FIGURES = ("min", "median", "p95", "p99", "max")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def montecarlo(out: Path, *args: str) -> dict:
    proc = subprocess.run(FORMATION + ["montecarlo", *STUDY, "--json", "--out", str(out), *args],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def without_wall(rows: list[dict]) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    base = tmp_path_factory.mktemp("montecarlo")
    return {jobs: (montecarlo(base / f"jobs{jobs}", "--jobs", str(jobs)), base / f"jobs{jobs}") for jobs in (1, 2)}


def test_the_json_has_the_issues_keys_and_a_distribution_each(studies):
    out, _ = studies[2]
    assert KEYS <= set(out)
    assert out["runs"] == 5 and out["jobs"] == 2
    for key in ("observer_settling_s", "formation_settling_s"):
        assert set(out[key]) == set(FIGURES)
        values = [math.inf if out[key][f] is None else out[key][f] for f in FIGURES]
        assert values == sorted(values) and values[0] > 0.0
    assert 0 <= out["never_settled"] <= 5 and 0.0 <= out["bound_15_holds_fraction"] <= 1.0
    assert out["wall_s"] > 0.0


def test_runs_csv_and_the_figures_are_written(studies):
    out, folder = studies[2]
    rows = read_runs_csv(folder / "runs.csv")
    assert [r["index"] for r in rows] == list(range(5))
    n = len(load_scenario("paper").followers)
    header = (folder / "runs.csv").read_text().splitlines()[0].split(",")
    assert header[:2] == ["index", "seed"] and header[-len(METRICS):] == list(METRICS)
    assert len(header) == 2 + 9 * n + len(METRICS)
    assert len({r["seed"] for r in rows}) == 5
    assert all(abs(r["dp_1_x"]) > 0 and abs(r["dobs_3_z"]) > 0 for r in rows)
    assert out["worst_seed"] in {r["seed"] for r in rows}
    for name in ("montecarlo_histogram.png", "montecarlo_cdf.png"):
        data = (folder / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 5000


def test_the_rows_are_the_same_whatever_jobs(studies):
    one = read_runs_csv(studies[1][1] / "runs.csv")
    two = read_runs_csv(studies[2][1] / "runs.csv")
    assert without_wall(one) == without_wall(two)
    for key in ("observer_settling_s", "formation_settling_s", "worst_seed", "never_settled", "bound_15_holds_fraction"):
        assert studies[1][0][key] == studies[2][0][key]


def test_formation_simulate_replays_the_worst_run(studies):
    out, folder = studies[2]
    worst = next(r for r in read_runs_csv(folder / "runs.csv") if r["seed"] == out["worst_seed"])
    argv = shlex.split(out["worst_replay"])
    assert argv[:2] == ["formation", "simulate"] and str(out["worst_seed"]) in argv
    proc = subprocess.run(FORMATION + argv[1:] + ["--json"], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    replay = run_metrics(summary, summary["bounds"]["observer_s"])
    for key in ("observer_settling_s", "formation_settling_s", "bound_15_holds"):
        assert replay[key] == worst[key], key
    for key in ("final_position_error_m", "steady_max_m", "steady_rms_m"):
        assert abs(replay[key] - worst[key]) <= 1e-9, key
