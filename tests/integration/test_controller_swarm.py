"""A user's controller in the swarm of real processes, through the Python API (bridge/api.py):
the example forms the paper's formation in lockstep and agrees with the reference simulator;
the swarm is held at a sim time and read there; bad classes are refused before anything starts."""
from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np

from bridge.api import start_swarm
from bridge.cli import main as formation

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = f"{ROOT / 'examples' / 'linear_consensus.py'}:LinearConsensus"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is not a process left behind
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def assert_gone(pids) -> None:
    deadline = time.monotonic() + 5
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in pids if _alive(p)]


def test_the_example_controller_forms_the_formation_in_lockstep_as_the_reference_does(tmp_path):
    # 6 s: the example is inside 1 cm of its slot from 5.4 s (the reference simulator, in-process tests)
    with start_swarm("paper", lockstep=True, duration_s=6, controller=EXAMPLE, out_dir=tmp_path / "run",
                     no_gcs=True) as run:
        run.advance_to(2.0)  # held: every vehicle at t = 2 s, every agent's last message of step 499
        tel, msg, leader = run.telemetry(1), run.message(1), run.message(0)
        assert tel["t_s"] == 2.0 and msg.step == 499 and leader.step == 499 and run.telemetry(0) is None
        assert run.state(1)["trusted"] == [0, 2, 3]
        summary = run.summary  # on to the end, every process stopped
        series = run.series(1)
        pids = run.pids
    assert summary["exit"] == "completed" and summary["processes_left"] == 0 and len(pids) == 7
    assert_gone(pids)
    assert summary["max_deviation_from_reference_m"] < 1e-3
    for label in ("1", "2", "3"):
        assert max(summary["formation_settling_s"][label][:3]) < 6.0
        assert summary["final_position_error_m"][label] < 0.01
    at = int(np.flatnonzero(series["t_s"] == 2.0)[0])  # what the agent stepped on at t = 2 s is what we read
    np.testing.assert_array_equal([series[f"p_{c}"][at] for c in "xyz"], tel["p_enu_m"])
    np.testing.assert_allclose([series[f"p_est_{c}"][at - 1] for c in "xyz"], msg.p_est_m)


BAD = '''
from agents.controller import Acceleration


class NoStep:
    def __init__(self, ctx):
        pass


class WrongShape:
    def __init__(self, ctx):
        pass

    def outer_step(self, k, t_s, p_m, v_mps, att_rad, inbox):
        return Acceleration((0.0, 0.0))
'''


def test_bad_controllers_are_refused_before_anything_starts(tmp_path, capsys):
    (tmp_path / "bad.py").write_text(BAD)
    for name, says in (("NoStep", "has no method outer_step"),
                       ("WrongShape", "refused before start: controller {}:WrongShape: vehicle 1, step 0 (t = 0.000 s)"
                                      ": outer_step returned Acceleration(a_mps2=(0.0, 0.0)")):
        out = tmp_path / name
        assert formation(["run", "paper", "--lockstep", "--port-base", "0", "--out", str(out),
                          "--controller", f"{tmp_path / 'bad.py'}:{name}"]) == 2
        assert says.format(tmp_path / "bad.py") in capsys.readouterr().err
        assert not out.exists()  # nothing was started
