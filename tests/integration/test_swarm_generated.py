"""A generated swarm of 10 followers (21 processes: 10 autopilots, 11 agents) as a user makes
and runs it: `formation scenario new`, then `formation run FILE --lockstep` with the outer rate
and the exchange given on the command line, which the launcher passes to every child."""
from __future__ import annotations

import json
import subprocess
import sys
import time

import numpy as np

from bridge.cli.simulate import simulate
from processes import alive

FORMATION = [sys.executable, "-m", "bridge.cli"]
DURATION_S = 4.0


def test_a_generated_10_follower_swarm_forms_in_lockstep_as_the_reference_does(tmp_path):
    scenario = tmp_path / "swarm10.toml"
    # Written with the one-sweep exchange, which diverges on this ring (its loop radius is 2.28)
    # and at the file's 250 Hz: the run forms only if --exchange and --outer-rate reach every child.
    gen = subprocess.run(FORMATION + ["scenario", "new", "--followers", "10", "--start-spread", "0.5", "--exchange",
                                      "jacobi", "-o", str(scenario)], capture_output=True, text=True, timeout=120)
    assert gen.returncode == 0, gen.stderr
    out = tmp_path / "run"
    proc = subprocess.run(FORMATION + ["run", str(scenario), "--lockstep", "--duration", str(DURATION_S),
                                       "--outer-rate", "100", "--exchange", "pipelined", "--port-base", "0", "--no-gcs",
                                       "--out", str(out), "--json"], capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    assert summary["outer_rate_hz"] == 100.0 and summary["sim_s"] == DURATION_S
    assert summary["max_deviation_from_reference_m"] < 1e-3
    # Formed: every follower's position errors inside 1 cm for the last half second and more.
    formed = [max(vals[:3]) for vals in summary["formation_settling_s"].values()]
    assert len(formed) == 10 and None not in formed and max(formed) < DURATION_S - 0.5, formed
    assert max(summary["final_position_error_m"].values()) < 0.01
    _, ref = simulate(str(scenario), profile="realistic", duration_s=DURATION_S, outer_rate_hz=100.0,
                      exchange="pipelined", with_bounds=False)
    ref_formed = [max(vals[:3]) for vals in ref["formation_settling_s"].values()]
    np.testing.assert_allclose(formed, ref_formed, atol=0.01 + 1e-9)
    steps = np.genfromtxt(out / "agent10.csv", delimiter=",", names=True)["t_s"]
    np.testing.assert_allclose(np.diff(steps), 0.01, atol=1e-9)  # the agents stepped at 100 Hz
    pids = json.loads((out / "run.json").read_text())["pids"]
    assert len(pids) == 21
    deadline = time.monotonic() + 5
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in pids if alive(p)]
