"""Disturbances in scenarios and runs: the [plant] / [disturbance] sections and the command-line
overrides, the controller's model kept apart from the plant's truth, the reference simulator and
the autopilot core flying the same plant from the same seeds, the robustness keys of the report,
and one lockstep swarm with wind, mismatch, lag and noise together reproducing the reference."""
from __future__ import annotations


import numpy as np
import pytest

from agents.frames import quaternion_ned_frd_from_euler
from bridge.cli import main as formation
from bridge.cli.autopilot import build_core
from bridge.runs.report import summarize
from sim.scenario import ScenarioError
from bridge.scenario.reader import load_scenario
from sim.modes import Mode
from sim.reference import ReferenceSimulator
from disturbance_samples import ALL_ON
from test_scenario import _refused, paper_doc, write

@pytest.fixture(scope="module")
def paper():
    return load_scenario("paper")


# --- the scenario: model and truth ---------------------------------------------------------

def test_the_paper_plant_is_its_model_and_nothing_disturbs_it(paper):
    for spec in paper.vehicles:
        assert spec.params == spec.nominal_params and not spec.plant.enabled and not spec.sensor.enabled
    assert not paper.disturbance.wind.enabled and paper.disturbance.seed == 0


def test_plant_section_changes_the_truth_not_the_model(tmp_path):
    doc = paper_doc()
    doc["plant"] = {"mass_ratio": 1.2, "inertia_ratio": 0.9, "thrust_constant_ratio": 0.95, "thrust_lag_ms": 30.0}
    doc["followers"][1]["plant"] = {"mass_kg": 0.7}  # absolute, for this vehicle only: over the shared ratio
    doc["disturbance"] = {"seed": 4, "wind_mps": [3.0, -1.0, 0.0], "turbulence": "light",
                          "sensor": {"pos_noise_m": 0.02, "att_bias_rad_per_sqrt_s": 1e-4}}
    doc["followers"][2]["sensor"] = {"pos_noise_m": 0.0}
    s = load_scenario(write(tmp_path, doc))
    f1, f2, f3 = s.followers
    assert f1.nominal.mass_kg == f2.nominal.mass_kg == 1.0  # what the laws use: [vehicle]
    assert f1.params.mass_kg == pytest.approx(1.2) and f2.params.mass_kg == 0.7
    assert f1.params.inertia_psi_kgm2 == pytest.approx(0.9 * 2.848e-2)
    assert f1.nominal.inertia_kgm2[1] == 2.848e-2
    assert f1.plant.thrust_constant_ratio == 0.95 and f1.plant.thrust_lag_s == pytest.approx(0.03)
    assert s.disturbance.seed == 4 and s.disturbance.wind.mean_enu_mps == (3.0, -1.0, 0.0)
    assert f1.sensor.pos_m == 0.02 and f1.sensor.att_bias_rad_per_sqrt_s == 1e-4
    assert f3.sensor.pos_m == 0.0 and f3.sensor.att_bias_rad_per_sqrt_s == 1e-4
    # Agent and autopilot agree on the wire's full scale: the controller's T_max, whatever the truth.
    assert s.mavlink_thrust_full_scale_n(1) == pytest.approx(2.5 * 9.8)


@pytest.mark.parametrize("mutate,field", [
    (lambda d: d.__setitem__("plant", {"mass_ratio": 1.1, "mass_kg": 1.2}), "plant.mass_kg"),
    (lambda d: d.__setitem__("plant", {"mass_ratio": -1.0}), "plant.mass_ratio"),
    (lambda d: d.__setitem__("plant", {"thrust_lag_ms": -5.0}), "plant.thrust_lag_ms"),
    (lambda d: d.__setitem__("plant", {"lag": 5.0}), "plant.lag"),
    (lambda d: d["followers"][2].__setitem__("plant", {"inertia_ratio": 0.0}), "followers[2].plant.inertia_ratio"),
    (lambda d: d.__setitem__("disturbance", {"turbulence": "gale"}), "disturbance.turbulence"),
    (lambda d: d.__setitem__("disturbance", {"seed": -2}), "disturbance.seed"),
    (lambda d: d.__setitem__("disturbance", {"seed": 1.5}), "disturbance.seed"),
    (lambda d: d.__setitem__("disturbance", {"wind_mps": [1.0, 2.0]}), "disturbance.wind_mps"),
    (lambda d: d.__setitem__("disturbance", {"turbulence_altitude_m": 1000.0}), "disturbance.turbulence_altitude_m"),
    (lambda d: d.__setitem__("disturbance", {"sensor": {"pos_noise_m": -0.1}}), "disturbance.sensor.pos_noise_m"),
    (lambda d: d.__setitem__("disturbance", {"sensor": {"gps": 1.0}}), "disturbance.sensor.gps"),
    (lambda d: d["followers"][0].__setitem__("sensor", {"vel_noise_mps": "big"}), "followers[0].sensor.vel_noise_mps"),
    (lambda d: d["followers"][0].__setitem__("vehicle", {"mass": 1.0}), "followers[0].vehicle.mass"),
], ids=["ratio-and-absolute", "negative-ratio", "negative-lag", "unknown-plant-key", "zero-inertia-ratio",
        "turbulence", "negative-seed", "float-seed", "wind-length", "altitude", "negative-noise", "unknown-sensor-key",
        "non-numeric-noise", "unknown-vehicle-key"])
def test_bad_disturbance_fields_are_refused_naming_them(tmp_path, mutate, field):
    doc = paper_doc()
    mutate(doc)
    assert field in _refused(tmp_path, doc)


def test_command_line_overrides_change_every_plant_and_keep_the_model(paper):
    s = paper.with_overrides(**ALL_ON, wind_from_deg=180.0)  # from the south: toward +y
    assert s.disturbance.wind.mean_enu_mps == pytest.approx((0.0, 6.0, 0.0))
    assert s.disturbance.wind.turbulence == "moderate" and s.disturbance.seed == 3
    for spec in s.vehicles:
        assert spec.params.mass_kg == pytest.approx(1.2) and spec.nominal.mass_kg == 1.0
        assert spec.plant.thrust_lag_s == pytest.approx(0.02) and spec.sensor.pos_m == 0.01
    again = s.with_overrides(mass_ratio=0.8, wind_mps=3.0)  # ratios are to the model, directions kept
    assert again.followers[0].params.mass_kg == pytest.approx(0.8)
    assert again.disturbance.wind.mean_enu_mps == pytest.approx((0.0, 3.0, 0.0))
    for bad, field in ((dict(wind_mps=-1.0), "wind"), (dict(mass_ratio=0.0), "mass_ratio"),
                       (dict(thrust_lag_ms=-3.0), "thrust_lag_s"), (dict(pos_noise_m=float("nan")), "pos_noise_m"),
                       (dict(turbulence="gale"), "turbulence"), (dict(seed=-1), "seed")):
        with pytest.raises(ScenarioError, match=field):
            paper.with_overrides(**bad)


def test_cli_refuses_a_bad_override_naming_it(capsys):
    assert formation(["simulate", "paper", "--duration", "0.1", "--mass-ratio", "-2"]) == 2
    assert "mass_ratio" in capsys.readouterr().err


# --- the same plant in the reference simulator and the autopilot ---------------------------

def test_the_autopilot_core_flies_and_reports_what_the_reference_simulator_does(paper):
    """Same seeds, same setpoints: the autopilot core's plant, wind and reports are bit for bit
    the reference simulator's; asking for the report any number of times changes none of it."""
    s = paper.with_overrides(profile="realistic", **ALL_ON)
    ref = ReferenceSimulator(s)
    core = build_core(s, 2, lockstep=True)
    loop, sensor = ref.inner[2], ref.sensors[2]
    n_out = core.steps_per_outer
    rng = np.random.default_rng(0)
    q0 = quaternion_ned_frd_from_euler((0.0, float(s.vehicle(2).initial.att_rad[1]), 0.0))
    for _ in range(12):  # the lockstep agent's stream at t = 0, each answered with the report
        assert core.offer_attitude_setpoint(q0, 0.4) is None
        first = core.measured_state
    assert core.request_mode(Mode.OFFBOARD) is None and core.arm() is None
    for k in range(60):
        p, v, yaw = ref.measured(2, k)
        m = core.measured_state
        for _ in range(k % 4):  # real-time telemetry asks at its own rates
            m = core.measured_state
        assert m.p_enu_m.tobytes() == p.tobytes() and m.v_enu_mps.tobytes() == v.tobytes() and m.att_rad[1] == yaw
        assert not np.array_equal(m.p_enu_m, core.state.p_enu_m)  # the noise is on: the report is not the truth
        att = (rng.uniform(-0.2, 0.2), yaw + rng.uniform(-0.1, 0.1), rng.uniform(-0.2, 0.2))
        assert core.offer_attitude_setpoint(quaternion_ned_frd_from_euler(att), float(rng.uniform(0.3, 0.6))) is None
        core.step(n_out)
        sp = core.target
        loop.set_attitude_target(sp.att_rad, sp.thrust_n)
        loop.advance(n_out)
        assert loop.state_vector.tobytes() == core.inner.state_vector.tobytes(), k
    assert first.p_enu_m.tobytes() == (s.vehicle(2).initial.p_enu_m + sensor.error(0)[0:3]).tobytes()
    assert core.inner.wind_enu_mps != (0.0, 0.0, 0.0) and core.inner.produced_thrust_n != core.inner.thrust_n


def test_reference_runs_are_reproducible_from_the_seed(paper):
    s = paper.with_overrides(profile="realistic", duration_s=1.0, **ALL_ON)
    a, b = ReferenceSimulator(s).run(), ReferenceSimulator(s).run()
    assert np.array_equal(a.p_m, b.p_m) and np.array_equal(a.p_meas_m, b.p_meas_m)
    c = ReferenceSimulator(s.with_overrides(seed=4)).run()
    assert not np.array_equal(a.p_m, c.p_m)
    # The logs keep both: what the agents read is the truth plus the noise.
    spread = (a.p_meas_m - a.p_m).std()
    assert spread == pytest.approx(0.01, rel=0.1)


# --- the report ------------------------------------------------------------------------------

def test_report_gives_steady_errors_and_a_band_chosen_for_the_noise(paper):
    quiet = paper.with_overrides(profile="realistic", duration_s=4.0, wind_mps=10.0)
    noisy = quiet.with_overrides(pos_noise_m=0.05)
    out = {}
    for name, s in (("quiet", quiet), ("noisy", noisy)):
        rec = ReferenceSimulator(s).run()
        out[name] = summarize(rec, 0.0, with_bounds=False), rec
    q, rec = out["quiet"]
    assert q["settling_band_m"] == q["tolerance_m"] and q["settling_band_basis"] == "tolerance_m"
    e = np.linalg.norm(rec.formation_error_m, axis=-1)
    for key in ("1", "2", "3"):
        window = rec.t_s >= q["steady_from_s"][key] - 1e-9
        assert q["steady_from_s"][key] == pytest.approx(3.0)  # never settled inside 0.01 m: the last quarter
        assert q["steady_max_m"][key] == pytest.approx(e[window, int(key) - 1].max())
        assert 0.0 < q["steady_rms_m"][key] <= q["steady_max_m"][key]
        assert q["formation_band_settling_s"][key] == [None, None, None] or None in q["formation_band_settling_s"][key]
    n, _ = out["noisy"]
    assert n["settling_band_m"] == pytest.approx(0.15)
    assert "position noise" in n["settling_band_basis"]
    assert n["disturbance"]["vehicles"]["1"]["sensor"]["pos_m"] == 0.05
    for key in ("formation_settling_s", "observer_settling_s", "final_position_error_m", "saturated_s", "bounds"):
        assert key in n or key == "bounds"


# --- the robustness conditions, as a campaign will run them ------------------------------------

def test_every_robustness_condition_applies_and_its_flags_give_the_same_overrides(paper):
    import argparse

    from bridge.runs.conditions import ROBUSTNESS_TABLE, SWEEPS, Condition
    from bridge.runs.conditions import FAULT_MATRIX
    from bridge.cli.disturbance_args import add_disturbance_arguments, disturbance_overrides
    from bridge.cli.options import add_fault_arguments, add_network_arguments, network_options

    parser = argparse.ArgumentParser()
    add_disturbance_arguments(parser)
    add_network_arguments(parser, link=True)
    add_fault_arguments(parser)
    for c in ROBUSTNESS_TABLE + FAULT_MATRIX + tuple(c for cs in SWEEPS.values() for c in cs):
        s = c.apply(paper)
        assert s.followers[0].nominal == paper.followers[0].nominal  # the controllers' model never moves
        args = parser.parse_args(c.flags())
        assert {**disturbance_overrides(args), **network_options(args)} == c.overrides, c.name
    names = [c.name for c in ROBUSTNESS_TABLE]
    assert len(set(names)) == len(names)
    with pytest.raises(ValueError, match="unknown override"):
        Condition("bad", "bad", {"windspeed": 3.0})


def test_verdict_tells_settled_formed_and_lost_formations_apart(paper):
    from bridge.runs.conditions import forms_limit_m, verdict

    assert forms_limit_m(paper) == pytest.approx(1.0)  # 10% of the 10 m offsets
    settled = {"steady_max_m": {"1": 0.004, "2": 0.005}, "formation_band_settling_s": {"1": [6.0, 7.0, 5.0],
                                                                                        "2": [6.5, 7.1, 5.2]}}
    assert verdict(settled, paper) == "settles"
    offset = {**settled, "formation_band_settling_s": {"1": [None, 7.0, 5.0], "2": [6.5, 7.1, 5.2]}}
    assert verdict(offset, paper) == "forms"
    assert verdict({**offset, "steady_max_m": {"1": 0.4, "2": 1.2}}, paper) == "does not form"
    assert verdict({**settled, "steady_max_m": {"1": float("nan"), "2": 0.1}}, paper) == "does not form"
