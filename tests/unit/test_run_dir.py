"""Run directories read back: a follower whose agent logged no step is reported as NaN."""
import math

import pytest

from bridge.runs.run_dir import _series_or_empty
from bridge.runs.series import CSV_COLUMNS, EmptySeries, read_series


def test_a_header_only_series_is_a_nan_row_for_the_record_and_an_error_for_read_series(tmp_path):
    path = tmp_path / "agent46.csv"
    path.write_text(",".join(CSV_COLUMNS) + "\n")
    with pytest.raises(EmptySeries, match="no row"):
        read_series(path)
    stub = _series_or_empty(path)
    assert set(stub) >= set(CSV_COLUMNS)
    assert stub["t_s"].tolist() == [0.0] and math.isnan(stub["p_x"][0]) and stub["stamp_ms"][0] == -1.0


def test_a_file_that_is_not_a_series_still_fails(tmp_path):
    path = tmp_path / "agent1.csv"
    path.write_text("a,b\n1,2\n")
    with pytest.raises(ValueError, match="missing columns"):
        _series_or_empty(path)


def test_run_json_rewritten_while_read_is_always_whole(tmp_path):
    """The launcher rewrites run.json while watchers read it: a reader must never catch it
    truncated (bridge/runs/json_file.py)."""
    import json
    import threading

    from bridge.runs.json_file import write_json

    path = tmp_path / "run.json"
    write_json(path, {"pids": []})
    done = threading.Event()
    bad = []

    def read() -> None:
        while not done.is_set():
            try:
                json.loads(path.read_text())
            except ValueError as exc:
                bad.append(exc)

    reader = threading.Thread(target=read)
    reader.start()
    try:
        for i in range(2000):
            write_json(path, {"pids": list(range(i % 50)), "zenoh_listen": {"1": ["tcp/127.0.0.1:1"]}})
    finally:
        done.set()
        reader.join()
    assert not bad, bad[:3]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.json"]  # no temporary file left



def test_a_real_time_record_ends_where_every_follower_that_flew_to_the_end_reached():
    """Real-time agents stop at their own instants: one whose last state came just before the
    others' last step ran to the end and sets the record's end; one that ended long before died
    and does not. In lockstep any shorter series died."""
    from bridge.runs.run_dir import record_end_s

    dt = 0.01
    assert record_end_s([20.0019, 20.0036, 19.9929], dt, True) == 19.9929 + 0.005  # grid to 19.99 s
    assert record_end_s([20.0019, 19.9829], dt, True) == 19.9829 + 0.005  # two steps short
    assert record_end_s([20.0019, 10.0], dt, True) == 20.0019 + 0.005  # the second died at 10 s
    # lockstep: the living end together; one a step short died (its controller failed at step 50)
    assert record_end_s([12.0, 12.0, 12.0], 0.004, False) == 12.002
    assert record_end_s([0.2, 0.196, 0.2], 0.004, False) == 0.2 + 0.002


def test_a_reused_run_directory_loses_the_earlier_runs_files_and_keeps_everything_else(tmp_path):
    """A run into a directory that holds an earlier one: the earlier run's outputs go (an
    agent16_timing.csv of a bigger swarm would set the new run's step-clock speed), the user's
    own files and the signing keys stay."""
    from bridge.swarm.launcher import clear_earlier_run

    earlier = ["run.json", "summary.json", "faults.json", "agent16.csv", "agent16_timing.csv", "agent16_trust.csv",
               "agent16_inputs.json", "agent16.stderr", "agent2-1.stderr", "autopilot16.stderr", "autopilot3-2.stderr",
               "vehicle16.log", "vehicle16.tlog", "vehicle16_truth.csv", "agent16.config.json", "agent2-1.config.json",
               "autopilot16.config.json"]
    mine = ["notes.txt", "agent16.csv.bak", "my_run.json", "vehicle_map.csv", "my.config.json"]
    for name in earlier + mine:
        (tmp_path / name).write_text("x")
    (tmp_path / "keys").mkdir()
    (tmp_path / "keys" / "vehicle1.key").write_text("k")
    assert sorted(clear_earlier_run(tmp_path)) == sorted(earlier)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(mine + ["keys"])
    assert (tmp_path / "keys" / "vehicle1.key").exists()
    assert clear_earlier_run(tmp_path) == []
