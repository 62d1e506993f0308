"""`formation campaign`: a matrix of conditions on both engines, its table, JSON and figure,
and a broken matrix file refused by name."""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bridge.runs.campaign import CampaignSpec
from bridge.cli.run import add_arguments
from bridge.runs.run_dir import load_record

FORMATION = [sys.executable, "-m", "bridge.cli"]

MATRIX = """
[[conditions]]
name = "clean"

[[conditions]]
name = "loss-50"
label = "50% estimate loss"
options = { net = "loss=0.5,seed=3" }

[[conditions]]
name = "kill-2"
label = "agent 2 killed at 1 s"
options = { fault = ["t=1 kill agent 2"] }
"""


def campaign(tmp_path: Path, *args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run(FORMATION + ["campaign", "paper", "--out", str(tmp_path / "out"), "--json", *args],
                          capture_output=True, text=True, timeout=timeout)


def test_the_reference_engine_runs_the_matrix_and_leaves_process_faults_to_the_swarm(tmp_path):
    matrix = tmp_path / "matrix.toml"
    matrix.write_text(MATRIX)
    proc = campaign(tmp_path, "--engine", "reference", "--matrix", str(matrix), "--duration", "8", "--jobs", "2")
    assert proc.returncode == 0, proc.stderr[-2000:]
    rows = {r["condition"]: r for r in json.loads(proc.stdout)}
    assert list(rows) == ["clean", "loss-50", "kill-2"]  # the matrix's order, whatever finished first
    clean, lossy = rows["clean"], rows["loss-50"]
    assert clean["messages_lost"] == 0 and lossy["messages_lost"] > 0.4 * 3 * 2 * 2000  # 3 edges x 2 ways x 2000 steps
    assert clean["observer_s"] < lossy["observer_s"]  # losing half the estimates slows the observer
    assert clean["deviation_from_reference_m"] is None and clean["logs_complete"]
    assert rows["kill-2"]["exit"].startswith("n/a") and rows["kill-2"]["formed"] is None
    out = tmp_path / "out"
    assert json.loads((out / "campaign.json").read_text()) == json.loads(proc.stdout)
    table = (out / "campaign.md").read_text()
    assert "| 50% estimate loss |" in table and "n/a" in table
    assert (out / "campaign.png").stat().st_size > 10_000
    assert "3/3" in proc.stderr  # the progress bar


def test_the_swarm_engine_runs_a_condition_as_a_lockstep_swarm(tmp_path):
    matrix = tmp_path / "matrix.toml"
    matrix.write_text(MATRIX.split("[[conditions]]")[0] + "[[conditions]]" + MATRIX.split("[[conditions]]")[3])
    proc = campaign(tmp_path, "--matrix", str(matrix), "--duration", "2.5")
    assert proc.returncode == 0, proc.stderr[-2000:]
    (row,) = json.loads(proc.stdout)
    assert row["condition"] == "kill-2" and row["exit"] == "completed"
    assert row["failsafes"] == 1  # vehicle 2, COM_OF_LOSS_T after the kill
    assert row["neighbour_changes"] >= 2  # followers 1 and 3 drop agent 2
    assert row["processes_left"] == 0 and row["logs_complete"]
    run_dir = tmp_path / "out" / "kill-2"
    assert (run_dir / "faults.json").exists()
    rec = load_record(run_dir)  # the largest error while the fault lasted: of followers 1 and 3, from 1 s on
    e = np.linalg.norm(rec.formation_error_m, axis=2)[rec.t_s >= 1.0][:, [0, 2]]
    assert row["fault_max_m"] == pytest.approx(float(e.max()))


EXAMPLE = f"{Path(__file__).resolve().parents[2] / 'examples' / 'linear_consensus.py'}:LinearConsensus"


def test_a_campaign_flies_the_controller_it_is_given_and_refuses_a_broken_one_before_running(tmp_path):
    """--controller as `formation run` and `simulate` take it: each condition flies that class
    (the reference engine's row is what `formation simulate` gives with it)."""
    matrix = tmp_path / "matrix.toml"
    matrix.write_text('[[conditions]]\nname = "clean"\n')
    proc = campaign(tmp_path, "--engine", "reference", "--matrix", str(matrix), "--duration", "4",
                    "--controller", EXAMPLE, "--controller-param", "kp=3")
    assert proc.returncode == 0, proc.stderr[-2000:]
    (row,) = json.loads(proc.stdout)
    assert "with controller" in proc.stderr and "LinearConsensus" in proc.stderr
    sim = subprocess.run(FORMATION + ["simulate", "paper", "--profile", "realistic", "--duration", "4", "--no-bounds",
                                      "--json", "--controller", EXAMPLE, "--controller-param", "kp=3"],
                         capture_output=True, text=True, timeout=120)
    assert sim.returncode == 0, sim.stderr[-2000:]
    paper = subprocess.run(FORMATION + ["simulate", "paper", "--profile", "realistic", "--duration", "4", "--no-bounds",
                                        "--json"], capture_output=True, text=True, timeout=120)
    flown, papers = json.loads(sim.stdout)["steady_max_m"], json.loads(paper.stdout)["steady_max_m"]
    assert row["steady_max_m"] == pytest.approx(max(flown.values()), rel=1e-9)
    assert abs(row["steady_max_m"] - max(papers.values())) > 1e-3  # not the paper's controller
    broken = campaign(tmp_path, "--engine", "reference", "--matrix", str(matrix), "--controller",
                      str(tmp_path / "nowhere.py") + ":X")
    assert broken.returncode == 2 and "nowhere.py" in broken.stderr and "no such file" in broken.stderr
    orphan = campaign(tmp_path, "--engine", "reference", "--matrix", str(matrix), "--controller-param", "kp=3")
    assert orphan.returncode == 2 and "--controller-param goes with --controller" in orphan.stderr
    # the swarm engine passes it to each `formation run` as that command's options
    spec = CampaignSpec("paper", (), controller=EXAMPLE, controller_params=("kp=3", "kv=2"))
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["paper", *spec.controller_argv()])
    assert args.controller == EXAMPLE and args.controller_param == ["kp=3", "kv=2"]


@pytest.mark.parametrize("text, words", [
    ("[[conditions]]\nlabel = 'x'\n", "conditions[0].name"),
    ("[[conditions]]\nname = 'a'\noptions = { windspeed = 3 }\n", "unknown override"),
    ("[[conditions]]\nname = 'a'\ncolour = 'red'\n", "unknown key"),
    ("conditions = [", "not valid TOML"),
])
def test_a_broken_matrix_file_is_refused_naming_the_field(tmp_path, text, words):
    matrix = tmp_path / "matrix.toml"
    matrix.write_text(text)
    proc = campaign(tmp_path, "--engine", "reference", "--matrix", str(matrix))
    assert proc.returncode == 2 and words in proc.stderr, proc.stderr
