"""--dask ADDRESS: a local Dask cluster of two worker processes on 127.0.0.1 gives the same
Monte Carlo rows and the same reference campaign rows as this machine's own cores."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from bridge.runs.montecarlo_stats import read_runs_csv

distributed = pytest.importorskip("distributed", reason="the cluster extra: pip install -e '.[cluster]'")

FORMATION = [sys.executable, "-m", "bridge.cli"]
STUDY = ["montecarlo", "paper", "--runs", "4", "--duration", "2", "--spread-position-m", "0.3",
         "--spread-observer-m", "0.3", "--seed", "2", "--net", "loss=0.2", "--json"]
MATRIX = """
[[conditions]]
name = "clean"

[[conditions]]
name = "loss-30"
options = { net = "loss=0.3,seed=4" }

[[conditions]]
name = "delay-20"
options = { net = "delay_ms=20" }
"""


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                                  dashboard_address=None) as c:
        yield c


def formation(*args: str) -> dict:
    proc = subprocess.run(FORMATION + list(args), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_montecarlo_on_dask_gives_the_local_rows(cluster, tmp_path):
    local = formation(*STUDY, "--jobs", "1", "--out", str(tmp_path / "local"))
    remote = formation(*STUDY, "--jobs", "2", "--dask", cluster.scheduler_address, "--out", str(tmp_path / "dask"))
    assert remote["where"] == cluster.scheduler_address
    workers = {w["id"] for w in cluster.scheduler_info["workers"].values()}
    assert len(workers) == 2
    rows = [[{k: v for k, v in r.items() if k != "wall_s"} for r in read_runs_csv(tmp_path / d / "runs.csv")]
            for d in ("local", "dask")]
    assert rows[0] == rows[1] and len(rows[0]) == 4
    for key in ("observer_settling_s", "formation_settling_s", "worst_seed", "never_settled", "bound_15_holds_fraction"):
        assert remote[key] == local[key], key


def test_campaign_reference_on_dask_gives_the_local_rows(cluster, tmp_path: Path):
    matrix = tmp_path / "matrix.toml"
    matrix.write_text(MATRIX)
    common = ["campaign", "paper", "--engine", "reference", "--matrix", str(matrix), "--duration", "2", "--json"]
    local = formation(*common, "--jobs", "1", "--out", str(tmp_path / "local"))
    remote = formation(*common, "--dask", cluster.scheduler_address, "--out", str(tmp_path / "dask"))
    strip = [[{k: v for k, v in r.items() if k != "wall_s"} for r in rows] for rows in (local, remote)]
    assert strip[0] == strip[1]
    assert [r["condition"] for r in remote] == ["clean", "loss-30", "delay-20"]
    assert all(r["exit"] == "completed" for r in remote)
    assert remote[1]["messages_lost"] > 0
