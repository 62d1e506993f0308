"""The Monte Carlo study's pure parts: run seeds and perturbations (seeded, deterministic), the
metrics of a run, the distribution, the worst run, runs.csv's schema, the batches, and the
refusals of bad options."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bridge.cli import main
from bridge.runs.campaign import CampaignSpec, run_campaign
from bridge.runs.conditions import Condition
from bridge.runs.montecarlo import StudySpec, batches, spread_flags, with_network_seed
from bridge.runs.montecarlo_stats import (METRICS, csv_columns, distribution, perturbation_columns, read_runs_csv,
                                          run_metrics, study_summary, worst_row, write_runs_csv)
from bridge.scenario.overrides import parse_channel_spec
from bridge.scenario.reader import load_scenario
from sim.perturbation import Spread, draw, perturbed, run_seed
from sim.scenario import ScenarioError


@pytest.fixture(scope="module")
def paper():
    return load_scenario("paper")


def test_run_seeds_are_a_function_of_the_study_seed_and_the_index():
    seeds = [run_seed(7, i) for i in range(200)]
    assert seeds == [run_seed(7, i) for i in range(200)]
    assert len(set(seeds)) == 200
    assert not set(seeds) & {run_seed(8, i) for i in range(200)}  # neighbouring studies share no run
    assert all(0 <= s < 2 ** 32 for s in seeds)
    with pytest.raises(ValueError, match="index"):
        run_seed(7, -1)
    with pytest.raises(ValueError, match="seed"):
        run_seed(-1, 0)


def test_a_perturbation_is_seeded_and_scaled_by_its_spread(paper):
    spread = Spread(position_m=0.5, velocity_mps=0.2, observer_m=0.1)
    a, b, c = draw(paper, spread, 11), draw(paper, spread, 11), draw(paper, spread, 12)
    assert np.array_equal(a.position_m, b.position_m) and np.array_equal(a.observer_m, b.observer_m)
    assert not np.allclose(a.position_m, c.position_m)
    # the same normals under every part's own scale: one spread does not move another's draw
    unit = draw(paper, Spread(1.0, 1.0, 1.0), 11)
    assert np.allclose(a.position_m, 0.5 * unit.position_m)
    assert np.allclose(a.velocity_mps, 0.2 * unit.velocity_mps)
    assert np.allclose(a.observer_m, 0.1 * unit.observer_m)
    assert np.array_equal(draw(paper, Spread(position_m=1.0), 11).position_m, unit.position_m)
    assert a.labels == tuple(f.label for f in paper.followers)


def test_the_perturbed_scenario_moves_followers_and_estimates_only(paper):
    spread = Spread(position_m=0.5, velocity_mps=0.2, observer_m=0.1)
    s, p = perturbed(paper, spread, 3)
    for n, (f0, f1) in enumerate(zip(paper.followers, s.followers)):
        assert np.allclose(f1.initial.p_enu_m, f0.initial.p_enu_m + p.position_m[n])
        assert np.allclose(f1.initial.v_enu_mps, f0.initial.v_enu_mps + p.velocity_mps[n])
        assert np.allclose(f1.observer_p0_m, f0.observer_p0_m + p.observer_m[n])
        assert np.array_equal(f1.initial.att_rad, f0.initial.att_rad)
        assert np.array_equal(f1.offset_m, f0.offset_m)
    assert s.leader == paper.leader
    # the default seed is the scenario's disturbance seed: one number names the whole run
    seeded = paper.with_overrides(seed=3)
    s2, _ = perturbed(seeded, spread)
    assert all(np.array_equal(a.initial.p_enu_m, b.initial.p_enu_m) for a, b in zip(s.followers, s2.followers))
    same, _ = perturbed(paper, Spread(), 3)
    assert same is paper


@pytest.mark.parametrize("field, value", [("position_m", -0.1), ("velocity_mps", math.nan), ("observer_m", math.inf)])
def test_a_bad_spread_is_refused_by_name(field, value):
    with pytest.raises(ScenarioError, match=field):
        Spread(**{field: value})


def summary_of(observer, formation, final=(0.01, 0.02)):
    """A `summarize`-shaped summary of two followers (None: never settled)."""
    keys = ("1", "2")
    return {"observer_settling_s": dict(zip(keys, observer)), "formation_band_settling_s": dict(zip(keys, formation)),
            "final_position_error_m": dict(zip(keys, final)), "steady_max_m": {"1": 0.1, "2": 0.3},
            "steady_rms_m": {"1": 0.05, "2": 0.02}}


def test_a_runs_metrics_are_its_worst_follower_and_bound_15():
    s = summary_of([[0.2, 0.5, 0.1], [0.3, 0.4, 0.2]], [[5.0, 6.0, 2.0], [7.5, 1.0, 3.0]])
    m = run_metrics(s, {"1": 0.6, "2": 0.6})
    assert (m["observer_settling_s"], m["formation_settling_s"]) == (0.5, 7.5)
    assert m["bound_15_holds"] and not m["never_settled"]
    assert (m["final_position_error_m"], m["steady_max_m"], m["steady_rms_m"]) == (0.02, 0.3, 0.05)
    assert not run_metrics(s, {"1": 0.45, "2": 0.6})["bound_15_holds"]  # follower 1's y axis is past its bound
    never = run_metrics(summary_of([[0.2, None, 0.1], [0.3, 0.4, 0.2]], [[5.0, 6.0, 2.0], [7.5, 1.0, 3.0]]),
                        {"1": 0.6, "2": 0.6})
    assert never["observer_settling_s"] == math.inf and never["never_settled"] and not never["bound_15_holds"]


def test_the_distribution_is_the_runs_own_values():
    d = distribution(float(v) for v in range(1, 101))
    assert d == {"min": 1.0, "median": 50.0, "p95": 95.0, "p99": 99.0, "max": 100.0}
    d = distribution([1.0, 2.0, 3.0, math.inf])
    assert (d["min"], d["median"], d["max"]) == (1.0, 2.0, math.inf)
    assert distribution([])["median"] is None


def rows_of(formation, observer=None):
    observer = observer or [0.5] * len(formation)
    return [{"index": i, "seed": 100 + i, "observer_settling_s": o, "formation_settling_s": f,
             "never_settled": not (math.isfinite(f) and math.isfinite(o)), "bound_15_holds": o < 0.6,
             "final_position_error_m": 0.01 * i, "error": None}
            for i, (f, o) in enumerate(zip(formation, observer))]


def test_the_worst_run_settles_last_and_never_settling_is_worst():
    assert worst_row(rows_of([3.0, 9.0, 4.0]))["index"] == 1
    assert worst_row(rows_of([3.0, 9.0, math.inf, 4.0]))["index"] == 2
    assert worst_row(rows_of([3.0, 3.0], [0.4, 0.7]))["index"] == 1  # tie: the observer decides
    summary = study_summary(rows_of([3.0, 9.0, math.inf, 4.0], [0.4, 0.5, 0.7, 0.3]))
    assert summary["runs"] == 4 and summary["never_settled"] == 1
    assert summary["worst_seed"] == 102 and summary["worst_index"] == 2
    assert summary["formation_settling_s"]["max"] is None  # JSON null: a run never settled
    assert summary["formation_settling_s"]["min"] == 3.0
    assert summary["bound_15_holds_fraction"] == 0.75


def test_runs_csv_has_the_seed_the_perturbation_and_every_metric(tmp_path, paper):
    p = draw(paper, Spread(0.5, 0.2, 0.1), 5)
    drawn = perturbation_columns(p)
    assert len(drawn) == 3 * 3 * len(paper.followers) and drawn["dp_2_y"] == p.position_m[1, 1]
    metrics = run_metrics(summary_of([[0.2, 0.5, 0.1], [0.3, 0.4, 0.2]], [[5.0, 6.0, 2.0], [math.inf, 1, 3]]),
                          {"1": 0.6, "2": 0.6})
    rows = [{"index": 1, "seed": 9, **drawn, **metrics, "wall_s": 0.3, "error": None},
            {"index": 0, "seed": 8, **drawn, **metrics, "wall_s": 0.2, "error": None}]
    path = write_runs_csv(rows, tmp_path / "runs.csv")
    header = path.read_text().splitlines()[0].split(",")
    assert header == csv_columns(rows) == ["index", "seed", *drawn, *METRICS]
    back = read_runs_csv(path)
    assert [r["index"] for r in back] == [0, 1]  # in index order
    assert back[0]["seed"] == 8 and back[0]["dp_2_y"] == drawn["dp_2_y"]
    assert back[0]["formation_settling_s"] == math.inf and back[0]["never_settled"] == 1
    assert back[0]["error"] is None


def test_batches_cover_every_run_once_in_order():
    for runs, jobs in ((1, 4), (10, 1), (1000, 2), (7, 3)):
        got = batches(runs, jobs)
        assert [i for a, b in got for i in range(a, b)] == list(range(runs))
        assert len(got) == min(runs, 4 * jobs)


def test_a_runs_overrides_carry_its_seed_to_the_network_and_the_replay():
    spec = StudySpec("paper", 3, Spread(position_m=0.25), 4, (("duration_s", 2.0), ("net", "loss=0.2,seed=1")))
    o = spec.run_overrides(2)
    assert o["seed"] == run_seed(4, 2)
    assert parse_channel_spec(o["net"]) == {"loss": 0.2, "seed": run_seed(4, 2)}
    argv = spec.replay_argv(2)
    assert argv[:3] == ["formation", "simulate", "paper"]
    assert argv[argv.index("--seed") + 1] == str(run_seed(4, 2))
    assert argv[argv.index("--spread-position-m") + 1] == "0.25" and "--spread-velocity-mps" not in argv
    assert spread_flags(Spread()) == []
    assert with_network_seed("delay_ms=20", 5) == "delay_ms=20.0,seed=5"
    with pytest.raises(ValueError, match="own seeds"):
        StudySpec("paper", 3, overrides=(("seed", 1),))
    with pytest.raises(ValueError, match="runs"):
        StudySpec("paper", 0)


@pytest.mark.parametrize("argv, says", [
    (["--runs", "2", "--spread-position-m", "-1"], "position_m"),
    (["--runs", "0"], "runs"),
    (["--runs", "2", "--jobs", "0"], "--jobs"),
    (["--runs", "2", "--net", "loss=2"], "loss"),
])
def test_formation_montecarlo_refuses_bad_options_by_name(argv, says, capsys):
    assert main(["montecarlo", "paper", *argv]) == 2
    assert says in capsys.readouterr().err


def test_the_swarm_engine_refuses_dask(capsys):
    spec = CampaignSpec("paper", (Condition("clean", "clean", {}),), "swarm", dask="tcp://127.0.0.1:1")
    with pytest.raises(ValueError, match="--engine reference"):
        run_campaign(spec)
    assert main(["campaign", "paper", "--dask", "tcp://127.0.0.1:1"]) == 2
    assert "--engine swarm" in capsys.readouterr().err


def test_histogram_bins_are_whole_outer_steps_centred_on_the_steps():
    from bridge.runs.plots import MAX_BINS, _step_bins

    step = 0.004
    values = np.round(np.arange(100, 260) * step, 6)
    edges = _step_bins(values)
    widths = np.diff(edges)
    assert np.allclose(widths, widths[0]) and np.isclose(widths[0] / step, round(widths[0] / step))
    assert len(edges) - 1 <= MAX_BINS + 1
    assert edges[0] < values.min() and edges[-1] > values.max()
    # no value sits on an edge (each bin holds whole steps)
    assert not np.isclose(values[:, None], edges[None, :]).any()
    assert _step_bins(np.array([1.0])) == 1
