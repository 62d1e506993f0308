"""The swarm as real processes: autopilots and agents over UDP MAVLink and Zenoh (free ports,
127.0.0.1 only), started by `formation run`; every PID is checked gone afterwards."""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bridge.cli.simulate import simulate
from processes import alive

FORMATION = [sys.executable, "-m", "bridge.cli"]


def _run(args, timeout=240):
    return subprocess.run(FORMATION + ["run", "paper", "--port-base", "0", *args], capture_output=True, text=True,
                          timeout=timeout)


def _wait_until_stepping(run_dir: Path, rows: int, timeout_s: float = 60.0) -> None:
    """Until follower 3's series has more than this many steps (the swarm is up and stepping).
    The header line is not a step: counting it, 100 steps (t up to 0.396 s at 250 Hz) passed for
    "more than 100", and a run stopped at once then reported sim_s = 0.4."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        csv = run_dir / "agent3.csv"
        if csv.exists() and csv.read_text().count("\n") - 1 > rows:
            return
        time.sleep(0.2)
    pytest.fail("the swarm did not start stepping")


def _assert_no_child_left(run_dir: Path) -> None:
    meta = json.loads((run_dir / "run.json").read_text())
    pids = meta["pids"]
    assert len(pids) == 7  # 3 autopilots, 4 agents (the virtual leader has no vehicle)
    pids.append(meta["fork_server_pid"])  # the process they were forked from (bridge/swarm/fork_server.py)
    deadline = time.monotonic() + 5
    while any(alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [p for p in pids if alive(p)]


@pytest.fixture(scope="module")
def lockstep_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("lockstep")
    proc = _run(["--lockstep", "--duration", "2", "--out", str(out), "--json", "--no-gcs"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out, json.loads(proc.stdout)


def test_lockstep_run_reproduces_the_reference_simulator(lockstep_run):
    out, summary = lockstep_run
    assert summary["max_deviation_from_reference_m"] < 1e-3
    _, ref = simulate("paper", profile="realistic", duration_s=2.0, with_bounds=False)
    step = 1.0 / 250.0
    for label, vals in ref["observer_settling_s"].items():
        for a, b in zip(vals, summary["observer_settling_s"][label]):
            assert abs(a - b) <= step + 1e-9, (label, a, b)
    for label, vals in ref["formation_settling_s"].items():
        for a, b in zip(vals, summary["formation_settling_s"][label]):
            assert (a is None and b is None) or abs(a - b) <= step + 1e-9, (label, a, b)


def test_lockstep_run_writes_a_complete_run_directory_and_leaves_no_process(lockstep_run):
    out, summary = lockstep_run
    for name in ["run.json", "summary.json"] + [f"agent{k}.csv" for k in range(4)] + \
            [f"vehicle{k}.tlog" for k in (1, 2, 3)] + [f"agent{k}.stderr" for k in range(4)]:
        assert (out / name).stat().st_size > 0, name
    from pymavlink import mavutil
    log = mavutil.mavlink_connection(str(out / "vehicle1.tlog"))
    types = set()
    while (m := log.recv_match()) is not None:
        types.add(m.get_type())
    assert {"HEARTBEAT", "SET_ATTITUDE_TARGET", "LOCAL_POSITION_NED"} <= types
    _assert_no_child_left(out)
    machine = summary["machine"]  # how busy the machine was, and what its host took (bridge/runs/host_load.py)
    assert machine["cores"] == os.cpu_count() and machine["busy_pct"] > 0
    assert abs(machine["busy_pct"] + machine["idle_pct"] + machine["steal_pct"] - 100.0) < 0.5
    again = subprocess.run(FORMATION + ["report", str(out), "--json", "--plot"], capture_output=True, text=True,
                           timeout=120)
    assert again.returncode == 0, again.stderr
    rendered = json.loads(again.stdout)
    assert rendered["observer_settling_s"] == summary["observer_settling_s"]
    assert {Path(p).name for p in rendered["plots"]} >= {"fig3_trajectories.png", "fig5_position_errors.png"}
    assert all(Path(p).stat().st_size > 10_000 for p in rendered["plots"])


def test_ctrl_c_mid_run_stops_every_process_and_keeps_the_run_directory(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(FORMATION + ["run", "paper", "--lockstep", "--port-base", "0", "--no-gcs", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_until_stepping(out, rows=100)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err[-2000:]
    meta = json.loads((out / "run.json").read_text())
    assert meta["exit"] == "interrupted"
    _assert_no_child_left(out)
    summary = json.loads((out / "summary.json").read_text())
    assert 0.4 < summary["sim_s"] < 20.0
    for k in range(4):
        lines = (out / f"agent{k}.csv").read_text().splitlines()
        assert len(lines) > 100 and lines[-1].count(",") == lines[0].count(",")  # no torn last row


def test_a_ground_station_on_the_gcs_port_sees_every_vehicle(tmp_path):
    from pymavlink import mavutil
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)
    port = gcs.port.getsockname()[1]
    proc = subprocess.Popen(FORMATION + ["run", "paper", "--realtime", "--duration", "3", "--port-base", "0",
                                         "--gcs", f"127.0.0.1:{port}", "--out", str(tmp_path / "run")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seen = {}
    try:
        deadline = time.monotonic() + 60
        while len(seen) < 3 and time.monotonic() < deadline:
            m = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=1)
            if m is not None:
                seen[m.get_srcSystem()] = m
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
        gcs.close()
    assert set(seen) == {2, 3, 4}
    assert all(m.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4 for m in seen.values())
    assert proc.returncode == 0, err[-2000:]
    _assert_no_child_left(tmp_path / "run")


def test_a_broken_scenario_is_refused_before_anything_starts(tmp_path):
    from importlib import resources
    bad = tmp_path / "bad.toml"
    bad.write_text(resources.files("bridge.scenario").joinpath("builtin", "paper.toml").read_text()
                   .replace("position_m = [0.8, 0.0, -5.0]", "position_m = [0.8, 0.0]"))
    proc = subprocess.run(FORMATION + ["run", str(bad), "--out", str(tmp_path / "run")], capture_output=True,
                          text=True, timeout=60)
    assert proc.returncode == 2
    assert "followers[0].position_m" in proc.stderr
    assert not (tmp_path / "run").exists()


def test_a_port_in_use_gets_a_clear_error(tmp_path):
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind(("127.0.0.1", 0))
    base = blocker.getsockname()[1] - 14541  # vehicle 1's offboard API port = 14541 + base
    try:
        if base <= 0:
            pytest.skip("the free port found is below 14541")
        proc = subprocess.run(FORMATION + ["run", "paper", "--port-base", str(base), "--out", str(tmp_path / "run")],
                              capture_output=True, text=True, timeout=60)
    finally:
        blocker.close()
    assert proc.returncode == 1
    assert f"udp port {base + 14541} (vehicle 1 offboard API) is already in use" in proc.stderr


def test_a_leader_flown_on_its_own_autopilot_reproduces_the_reference(tmp_path):
    out = tmp_path / "run"
    proc = _run(["--lockstep", "--leader", "vehicle", "--duration", "1", "--no-gcs", "--out", str(out), "--json"])
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    assert summary["max_deviation_from_reference_m"] < 1e-3
    pids = json.loads((out / "run.json").read_text())["pids"]
    assert len(pids) == 8 and not [p for p in pids if alive(p)]
    assert (out / "vehicle0.tlog").stat().st_size > 0


def _free_port(kind=socket.SOCK_DGRAM) -> int:
    s = socket.socket(socket.AF_INET, kind)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def test_an_agent_whose_autopilot_does_not_answer_retries_with_back_off_and_says_so():
    t0 = time.monotonic()
    proc = subprocess.run(FORMATION + ["agent", "--scenario", "paper", "--vehicle", "1", "--mavlink-port",
                                       str(_free_port()), "--autopilot-timeout", "4", "--zenoh-listen",
                                       f"tcp/127.0.0.1:{_free_port(socket.SOCK_STREAM)}"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 1
    assert proc.stderr.count("not answering") >= 1 and "retrying" in proc.stderr
    assert "no heartbeat from vehicle 1" in proc.stderr
    assert time.monotonic() - t0 < 30


def test_a_killed_launcher_leaves_no_process_behind(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(FORMATION + ["run", "paper", "--lockstep", "--port-base", "0", "--no-gcs", "--out", str(out)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        _wait_until_stepping(out, rows=50)
        meta = json.loads((out / "run.json").read_text())
        pids = meta["pids"] + [meta["fork_server_pid"]]
        assert len(pids) == 8 and all(alive(p) for p in pids)
        proc.kill()  # SIGKILL: the launcher cannot clean up; the children and their fork server must go by themselves
        proc.wait(timeout=10)
        deadline = time.monotonic() + 15
        while any(alive(p) for p in pids) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not [p for p in pids if alive(p)]
    finally:
        if proc.poll() is None:
            proc.kill()


def test_the_swarm_runs_through_a_zenoh_router(tmp_path):
    import zenoh
    port = _free_port(socket.SOCK_STREAM)
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    router = zenoh.open(cfg)
    try:
        out = tmp_path / "run"
        proc = _run(["--lockstep", "--duration", "1", "--no-gcs", "--zenoh-router", f"tcp/127.0.0.1:{port}",
                     "--out", str(out), "--json"])
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert json.loads(proc.stdout)["max_deviation_from_reference_m"] < 1e-3
        _assert_no_child_left(out)
    finally:
        router.close()


def test_a_real_time_run_of_the_paper_scenario_forms_the_formation(tmp_path):
    out = tmp_path / "run"
    proc = _run(["--realtime", "--no-gcs", "--out", str(out), "--json"], timeout=180)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    machine = summary["machine"]  # said with every timing failure: the host's share is the usual cause
    assert summary["sim_s"] > 19.0
    for label, vals in summary["formation_settling_s"].items():
        assert all(t is not None and t < 9.5 for t in vals[:3]), (label, vals, machine)
    assert max(summary["final_position_error_m"].values()) < 0.01, machine
    # The observer converges as in the reference: every estimate is inside the 0.01 m band 0.6 s
    # into the run (the reference: 0.56 s) and at the end. Its settling time (the last exit from the
    # band) is not asserted: in real time it is at the mercy of the machine (once in CI every
    # process stalled 60 ms at t = 4.37 s, which pushed one estimate 1.2 cm out for 0.2 s).
    # "0.6 s into the run" is 0.6 s of stepping on time: when the host stalls every process (CI:
    # 45 of each agent's first 250 steps late, gaps up to 27 ms, the host's other load), the
    # estimates come that much later. So the band is asserted from 0.6 s plus the wall time the
    # slowest agent lost to late steps before t = 0.6 s, for 0.1 s (quiet: 7-31 ms). Over 20
    # real-time runs of 12-19 (0-28% of the first steps late) 19 are inside the band by then; the
    # one that is not lost 145 ms before 0.6 s and 117 ms more after it.
    from bridge.runs.run_dir import load_record, step_timings
    record = load_record(out)
    err = np.abs(record.observer_error_m).max(axis=2)  # (K, N): worst axis
    t = record.t_s
    dt = 1.0 / summary["outer_rate_hz"]
    lost_s = 0.0
    for rows in step_timings(out):
        gaps = np.diff(rows["wall_s"])[rows["t_s"][1:] <= 0.6]
        lost_s = max(lost_s, float(np.sum(np.maximum(gaps - dt, 0.0))))
    by_s = 0.6 + lost_s
    assert np.all(err[(t >= by_s) & (t <= by_s + 0.1)] < 0.01), \
        f"an estimate is not inside 0.01 m by {by_s:.3f} s (0.6 s, and {lost_s * 1e3:.0f} ms lost to late steps); " \
        f"the machine meanwhile: {machine}"
    assert np.all(err[-50:] < 0.01), machine
    assert max(summary["max_thrust_n"].values()) <= 24.5 + 1e-6
    _assert_no_child_left(out)


def test_a_child_that_dies_fails_the_run_naming_it_when_asked_to_stop_on_the_first_failure(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen(FORMATION + ["run", "paper", "--lockstep", "--port-base", "0", "--no-gcs", "--out", str(out),
                                         "--stop-on-failure"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_until_stepping(out, rows=50)
        meta = json.loads((out / "run.json").read_text())
        os.kill(meta["pids"][1], signal.SIGKILL)  # the children start in order: autopilot1, autopilot2, ...
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1
    assert "autopilot2 exited with code -9" in err
    assert json.loads((out / "run.json").read_text())["exit"].startswith("failed: autopilot2")
    _assert_no_child_left(out)


def test_a_lockstep_swarm_with_the_pipelined_exchange_reproduces_the_reference(tmp_path):
    """The pipelined exchange's plans travel over Zenoh (payload version 2) and the swarm at
    100 Hz does what the reference simulator does: the observer settles within 0.6 s."""
    from importlib import resources
    text = resources.files("bridge.scenario").joinpath("builtin", "paper.toml").read_text()
    text = text.replace("outer_rate_hz = 250.0", "outer_rate_hz = 100.0")
    text = text.replace("predict_neighbours = true", 'predict_neighbours = true\nexchange = "pipelined"')
    assert 'exchange = "pipelined"' in text and "outer_rate_hz = 100.0" in text
    path = tmp_path / "paper-pipelined.toml"
    path.write_text(text)
    out = tmp_path / "run"
    proc = subprocess.run(FORMATION + ["run", str(path), "--lockstep", "--port-base", "0", "--duration", "1.5",
                                       "--no-gcs", "--out", str(out), "--json"], capture_output=True, text=True,
                          timeout=240)
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    assert summary["max_deviation_from_reference_m"] < 1e-3
    assert all(max(v) < 0.6 for v in summary["observer_settling_s"].values())
    _assert_no_child_left(out)


def test_a_second_launcher_on_the_run_directory_of_a_running_swarm_is_refused_and_the_run_goes_on(tmp_path):
    out = tmp_path / "run"
    first = subprocess.Popen(FORMATION + ["run", "paper", "--lockstep", "--duration", "3", "--port-base", "0", "--no-gcs",
                                          "--out", str(out), "--json"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        _wait_until_stepping(out, rows=50)
        second = subprocess.run(FORMATION + ["run", "paper", "--lockstep", "--duration", "1", "--port-base", "0",
                                             "--no-gcs", "--out", str(out)], capture_output=True, text=True, timeout=60)
        assert second.returncode == 2
        assert f"in use by another formation run (launcher PID {first.pid})" in second.stderr, second.stderr[-2000:]
        stdout, stderr = first.communicate(timeout=180)
    finally:
        if first.poll() is None:
            first.kill()
            first.wait()
    assert first.returncode == 0, stderr[-3000:]
    summary = json.loads(stdout)
    assert summary["sim_s"] > 2.9 and summary["max_deviation_from_reference_m"] < 1e-3  # its files were left alone
    _assert_no_child_left(out)
