"""The compiled whole-run loop (sim/engine.py) against the general loop (sim/reference.py): the same
RunRecord, array for array, on every built-in controller (the paper's follower with either
exchange, the virtual and the flown leader), both profiles, the built-in swarms, each
disturbance and the network model; the same tables (settling times, final errors) on one full
run of `paper`; and the fall-back to the general loop where the compiled loop does not reach."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from bridge.runs.report import summarize
from bridge.scenario.overrides import apply_overrides
from bridge.scenario.reader import load_scenario
from sim import engine
from sim.reference import ReferenceSimulator

ARRAYS = ("t_s", "leader_p_m", "leader_v_mps", "p_m", "v_mps", "att_rad", "att_d_rad", "thrust_n", "saturated",
          "p_est_m", "v_est_mps", "p_meas_m", "v_meas_mps", "att_meas_rad")
NETWORK_EXTRA = ("messages_lost", "neighbour_changes", "trust_changes")
ROOT = Path(__file__).resolve().parents[2]
FINAL_ERROR_TOL_M = 1e-9  # the bound on the final errors (the loops agree to the bit)


def both(name: str, **options):
    """(compiled record, general record) of the scenario with the command line's options."""
    s = apply_overrides(load_scenario(name), options)
    assert engine.engine_for(s) == engine.COMPILED
    compiled = engine.simulate(s)
    assert compiled.extra["engine"] == engine.COMPILED
    return compiled, ReferenceSimulator(s).run()


def assert_same_record(a, b) -> None:
    for name in ARRAYS:
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert x.shape == y.shape, name
            np.testing.assert_array_equal(x, y, err_msg=name)
    assert a.labels == b.labels
    for key in NETWORK_EXTRA:
        assert a.extra.get(key) == b.extra.get(key), key


@pytest.mark.parametrize("options", [
    {"profile": "ideal"},
    {"profile": "realistic"},
    {"leader_kind": "vehicle"},
    {"leader_kind": "vehicle", "profile": "realistic"},
    {"exchange": "pipelined"},
], ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()))
def test_paper_controllers_and_profiles(options):
    assert_same_record(*both("paper", duration_s=2.0, **options))


@pytest.mark.parametrize("name", ["swarm16", "swarm50", "complete16"])
def test_built_in_swarms(name):
    assert_same_record(*both(name, duration_s=0.4))


@pytest.mark.parametrize("options", [
    {"wind_mps": 4.0},
    {"wind_mps": 3.0, "turbulence": "severe", "seed": 5},
    {"mass_ratio": 1.15},
    {"thrust_lag_ms": 40.0},
    {"drag_quadratic_kgpm": 0.08},
    {"pos_noise_m": 0.05, "vel_noise_mps": 0.03, "att_noise_rad": 0.01, "seed": 2},
    {"pos_noise_m": 0.05, "leader_kind": "vehicle", "wind_mps": 2.0, "turbulence": "light"},
], ids=lambda o: ",".join(f"{k}={v}" for k, v in o.items()))
def test_disturbances(options):
    assert_same_record(*both("paper", duration_s=2.0, **options))


@pytest.mark.parametrize("name,options", [
    ("paper", {"net": "loss=0.3,burst=4,delay_ms=10,jitter_ms=8,reorder=0.1,seed=3"}),
    ("paper", {"net": "loss=0.2", "leader_kind": "vehicle", "exchange": "pipelined"}),
    ("swarm16", {"net": "loss=0.15,delay_ms=9", "partition": ["0.3:1.2:3,4,5"]}),
    ("complete16", {"net": "jitter_ms=15,dup=0.2"}),
], ids=["paper-burst-delay-reorder", "paper-loss-flown-pipelined", "swarm16-partition", "complete16-jitter"])
def test_network(name, options):
    compiled, general = both(name, duration_s=1.6, **options)
    assert_same_record(compiled, general)
    assert sum(general.extra["messages_lost"].values()) > 0 or "jitter_ms" in options["net"]


def test_partition_readmission_reasons():
    """A partition long enough that the cut-off followers leave their slots: drops for age, refusals
    while off the slot, re-admissions; every change and its reason as the general loop logs it."""
    compiled, general = both("paper", duration_s=6.0, partition=["1:3:3"], net="loss=0.05")
    assert_same_record(compiled, general)
    reasons = {c[4].split(" ")[0] for c in general.extra["trust_changes"]}
    assert {"its", "a"} <= reasons


def test_full_paper_run_prints_the_same_tables():
    """One full run of `paper`: the settling times and final errors of the two loops' summaries."""
    s = load_scenario("paper")
    a, b = engine.simulate(s), ReferenceSimulator(s).run()
    sa, sb = summarize(a, 1.0), summarize(b, 1.0)
    for key in ("observer_settling_s", "formation_settling_s", "formation_band_settling_s"):
        assert sa[key] == sb[key], key
    for label, err in sb["final_position_error_m"].items():
        assert abs(sa["final_position_error_m"][label] - err) <= FINAL_ERROR_TOL_M


def test_general_loop_where_the_compiled_loop_does_not_reach():
    s = load_scenario("paper")
    assert engine.general_reason(s) is None
    flying = dataclasses.replace(s)
    object.__setattr__(flying, "mission", ("a mission item",))  # the mission leader's field (sim/mission.py)
    assert engine.engine_for(flying) == engine.GENERAL and "mission" in engine.general_reason(flying)
    user = apply_overrides(s, {"controller": f"{ROOT / 'examples' / 'linear_consensus.py'}:LinearConsensus",
                               "duration_s": 0.2})
    assert engine.engine_for(user) == engine.GENERAL and "controller" in engine.general_reason(user)
    record = engine.simulate(user)
    assert record.extra["engine"] == engine.GENERAL
    np.testing.assert_array_equal(record.p_m, ReferenceSimulator(user).run().p_m)


def test_a_message_not_finite_runs_the_general_loop(monkeypatch):
    """Where the compiled loop stops (a message not finite), simulate runs the general loop, which
    raises EstimateMessage's error or, as here, runs: the record says so."""
    s = load_scenario("paper").with_overrides(duration_s=0.2)
    monkeypatch.setattr(engine, "run_steps", lambda k0, k1, *arrays: k0)  # every span stops at its first step
    record = engine.simulate(s)
    assert record.extra["engine"] == engine.GENERAL and record.extra["engine_reason"] == engine.NOT_FINITE
    np.testing.assert_array_equal(record.p_m, ReferenceSimulator(s).run().p_m)


def test_finite_message_is_what_estimate_message_checks():
    from sim.engine_kernel import finite_message
    row, plan = np.ones(22), np.ones(6)
    assert finite_message(row, plan)
    for bad in (np.nan, np.inf):
        for where in ("row", "t", "plan"):
            r, p = row.copy(), plan.copy()
            if where == "plan":
                p[2] = bad
            else:
                r[0 if where == "t" else 7] = bad
            assert not finite_message(r, p), (bad, where)
