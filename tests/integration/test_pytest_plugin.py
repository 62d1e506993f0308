"""The pytest plugin as a user meets it: a folder outside the repository with a user's test file
and a user's controller module, plain ``pytest`` run there (the plugin found by its ``pytest11``
entry point: the package is installed, in editable mode, in this interpreter's environment). A
test that passes; one that fails on purpose, whose controller raises inside a step, and whose
report shows the run's summary (the vehicle, the step and the traceback among it) and each
process's log; no process left behind."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from processes import alive

ROOT = Path(__file__).resolve().parents[2]

USER_CONTROLLER = '''
from agents.controller import Acceleration


class HoverThenFail:
    """Asks for no acceleration; vehicle 2 raises at step 50 (t = 0.2 s)."""

    def __init__(self, ctx):
        self.label = ctx.label

    def outer_step(self, k, t_s, p_m, v_mps, att_rad, inbox):
        if self.label == 2 and k == 50:
            raise ZeroDivisionError("the user's bug")
        return Acceleration((0.0, 0.0, 0.0))
'''

USER_TESTS = '''
def test_the_paper_swarm_reproduces_the_reference(formation_swarm):
    run = formation_swarm("paper", lockstep=True, duration_s=1)
    assert run.summary["max_deviation_from_reference_m"] < 1e-5
    assert run.summary["processes_left"] == 0
    assert run.series(1)["t_s"][-1] == 1.0


def test_my_controller_completes(formation_swarm):  # fails on purpose: the controller raises at step 50
    run = formation_swarm("paper", lockstep=True, duration_s=1, controller="my_controller:HoverThenFail")
    assert run.summary["exit"] == "completed"
'''


def test_a_users_tests_in_a_fresh_folder_pass_and_a_failing_one_reports_the_run(tmp_path):
    folder = tmp_path / "user_project"  # /tmp/...: outside the repository
    folder.mkdir()
    assert ROOT not in folder.parents
    (folder / "my_controller.py").write_text(USER_CONTROLLER)
    (folder / "test_formation.py").write_text(USER_TESTS)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "PYTEST_ADDOPTS", "PYTEST_PLUGINS")}
    proc = subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "--basetemp", str(tmp_path / "bt")],
                          cwd=folder, env=env, capture_output=True, text=True, timeout=300)
    out = proc.stdout
    assert proc.returncode == 1, out[-3000:] + proc.stderr[-2000:]
    assert "plugins:" in out and "formation-sitl" in out  # found by its entry point, nothing named it
    assert "1 failed, 1 passed" in out, out[-3000:]
    failed = out[out.index("test_my_controller_completes ____"):]
    assert "- formation swarm 0 (" in failed and ": summary -" in failed
    summary = dict(line.split(": ", 1) for line in failed[failed.index(": summary -"):].splitlines()[1:]
                   if line and not line.startswith(("-", "=")) and ": " in line)
    assert json.loads(summary["max_deviation_from_reference_m"]) is None  # the reference fails at that step too
    assert json.loads(summary["sim_s"]) < 1.0  # the run stopped when the controller failed
    exit_ = json.loads(summary["exit"])
    assert exit_.startswith("failed: agent2: its controller failed (exit code 4)")
    for part in ("vehicle 2, step 50 (t = 0.200 s)", "ZeroDivisionError: the user's bug", "Traceback",
                 "my_controller.py"):
        assert part in exit_, part
    assert "agent2 log (last 15 lines) -" in failed and "autopilot1 log (last 15 lines) -" in failed
    # every process of both runs is gone
    runs = sorted({r.resolve() for r in (tmp_path / "bt").glob("*/swarm0/run.json")})  # (and pytest's *current links)
    assert len(runs) == 2
    pids = [p for r in runs for p in json.loads(r.read_text())["pids"]]
    assert len(pids) == 14
    deadline = time.monotonic() + 5
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in pids if alive(p)]
