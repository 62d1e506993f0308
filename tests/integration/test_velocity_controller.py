"""A controller that commands velocity (examples/velocity_consensus.py) flown by the swarm of real
processes in lockstep: every agent sends SET_POSITION_TARGET_LOCAL_NED, every autopilot flies it
with its position controller, the formation forms, and the run reproduces the reference
simulator to float32 rounding."""
from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from bridge.runs.run_dir import load_record

pytestmark = pytest.mark.integration

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = f"{ROOT / 'examples' / 'velocity_consensus.py'}:VelocityConsensus"
DURATION_S = 1.0  # 250 steps of 33 processes on a small machine; the errors fall below a third by then
FORMED_FRACTION = 0.35  # the formation errors at the end, at most this fraction of those at t = 0
DEVIATION_M = 1e-7  # from the reference simulator: float32 rounding (telemetry, setpoints)


def test_the_velocity_example_forms_swarm16_in_lockstep_and_reproduces_the_reference(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "bridge.cli", "run", "swarm16", "--lockstep", "--port-base", "0",
                           "--no-gcs", "--duration", str(DURATION_S), "--controller", EXAMPLE, "--out", str(out),
                           "--json"], capture_output=True, text=True, timeout=600, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    assert summary["exit"] == "completed" and summary["processes_left"] == 0
    assert summary["max_deviation_from_reference_m"] < DEVIATION_M
    record = load_record(out)
    error = np.linalg.norm(record.formation_error_m, axis=2)  # (K, 16)
    assert error.shape[1] == 16 and record.t_s[-1] == pytest.approx(DURATION_S)
    assert error[-1].max() < FORMED_FRACTION * error[0].max()
    assert error[-1].mean() < FORMED_FRACTION * error[0].mean()
    # What the autopilot was sent: position targets, at least one per step, and no attitude
    # setpoint once they began (the one before them: the agent's probe of the frozen vehicle's state)
    log = mavutil.mavlink_connection(str(out / "vehicle1.tlog"), dialect="common")
    setpoints = []
    while (m := log.recv_match(type=["SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET"])) is not None:
        setpoints.append(m.get_type())
    first = setpoints.index("SET_POSITION_TARGET_LOCAL_NED")
    assert Counter(setpoints[first:]) == {"SET_POSITION_TARGET_LOCAL_NED": len(setpoints) - first}
    assert len(setpoints) - first >= round(DURATION_S * record.scenario.outer_rate_hz)
