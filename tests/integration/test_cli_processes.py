"""`python -m bridge.cli ...` as a child process: the commands' JSON, their refusals and exit
codes, and one lockstep swarm with every disturbance on."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from disturbance_samples import ALL_ON

from bridge.scenario.reader import load_scenario
from sim.wind import WindField


def test_formation_scenario_new_writes_a_file_and_prints_the_graph_figures(tmp_path):
    out = tmp_path / "grid12.toml"
    proc = subprocess.run([sys.executable, "-m", "bridge.cli", "scenario", "new", "--followers", "12", "--shape",
                           "grid", "--topology", "knn:3", "--leader-links", "2", "--seed", "5", "-o", str(out),
                           "--json"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    fig = json.loads(proc.stdout)
    s = load_scenario(out)
    assert fig["followers"] == 12 and len(fig["leader_hearers"]) == 2
    d = s.graph.degrees()
    assert (fig["degree_min"], fig["degree_max"]) == (int(d.min()), int(d.max())) and d.min() >= 3
    assert fig["jacobi_radius"] == pytest.approx(s.graph.jacobi_radius())
    assert 0 < fig["algebraic_connectivity"] and 0 < fig["leader_connectivity"] < fig["degree_max"]
    assert fig["exchange"] == s.exchange.kind


def test_cli_prints_json_with_the_documented_keys():
    out = subprocess.run([sys.executable, "-m", "bridge.cli", "simulate", "paper", "--duration", "1", "--json",
                          "--no-bounds"], capture_output=True, text=True, timeout=120, check=True)
    data = json.loads(out.stdout)
    for key in ("observer_settling_s", "formation_settling_s", "final_position_error_m", "max_thrust_n",
                "max_tilt_rad", "sim_s", "wall_s"):
        assert key in data
    assert set(data["observer_settling_s"]) == {"1", "2", "3"}
    assert len(data["formation_settling_s"]["1"]) == 6
    assert data["sim_s"] == pytest.approx(1.0)


def test_cli_refuses_a_broken_scenario_naming_the_field(tmp_path):
    from importlib import resources
    text = resources.files("bridge.scenario").joinpath("builtin", "paper.toml").read_text()
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("mass_kg = 1.0", "mass_kg = -1.0", 1))
    out = subprocess.run([sys.executable, "-m", "bridge.cli", "simulate", str(bad)], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 2
    assert "vehicle" in out.stderr and "mass_kg" in out.stderr


def test_simulate_json_has_the_robustness_keys():
    proc = subprocess.run([sys.executable, "-m", "bridge.cli", "simulate", "paper", "--profile", "realistic",
                           "--duration", "2", "--json", "--no-bounds", "--wind", "3", "--turbulence", "light",
                           "--pos-noise-m", "0.01", "--thrust-lag-ms", "20", "--mass-ratio", "1.2", "--seed", "5"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    d = json.loads(proc.stdout)
    assert set(d["steady_rms_m"]) == set(d["steady_max_m"]) == {"1", "2", "3"}
    assert d["disturbance"]["seed"] == 5 and d["disturbance"]["turbulence"] == "light"
    assert d["disturbance"]["vehicles"]["2"]["mass_ratio"] == pytest.approx(1.2)
    assert d["settling_band_m"] == pytest.approx(0.03)


def paper_with(**overrides):
    return load_scenario("paper").with_overrides(**overrides)


def test_lockstep_swarm_with_wind_mismatch_lag_and_noise_reproduces_the_reference(tmp_path):
    """3 s (750 outer steps, through the observer's settling and the first saturated second) with
    wind and turbulence, a 20% heavier plant, a 20 ms rotor lag and 1 cm position noise."""
    out = tmp_path / "run"
    flags = ["--wind", "6", "--turbulence", "moderate", "--mass-ratio", "1.2", "--thrust-lag-ms", "20",
             "--pos-noise-m", "0.01", "--seed", "3"]
    proc = subprocess.run([sys.executable, "-m", "bridge.cli", "run", "paper", "--lockstep", "--duration", "3",
                           "--port-base", "0", "--no-gcs", "--json", "--out", str(out), *flags],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    assert summary["max_deviation_from_reference_m"] < 1e-3
    assert summary["max_measured_deviation_from_reference_m"] < 1e-3
    assert summary["disturbance"]["vehicles"]["1"]["thrust_lag_s"] == pytest.approx(0.02)
    # The autopilots logged the truth beside what they reported; the agents read the report.
    truth = np.genfromtxt(out / "vehicle1_truth.csv", delimiter=",", names=True)
    agent = np.genfromtxt(out / "agent1.csv", delimiter=",", names=True)
    assert len(truth) == 751 and np.array_equal(truth["stamp_ms"], agent["stamp_ms"])
    noise = agent["p_x"] - truth["p_x"]
    assert noise.std() == pytest.approx(0.01, rel=0.15)
    assert np.allclose(agent["p_x"], truth["p_meas_x"], atol=1e-6)  # float32 on the wire
    # ... in the very gusts the reference simulator draws for vehicle 1 from seed 3.
    field = WindField(paper_with(**ALL_ON).disturbance.wind, 3, 1, 0.004)
    assert [field.velocity_enu(k) for k in range(751)] == list(zip(truth["wind_x"], truth["wind_y"], truth["wind_z"]))
    assert truth["wind_x"].std() > 0.1
