"""`formation run SCENARIO --leader vehicle` on a scenario with a mission: the leader's own
autopilot flies it (AUTO.MISSION, no setpoint from its agent), the followers form around the
moving leader, lockstep reproduces the reference simulator, and two lockstep runs write the
same logs. The mission comes from a QGroundControl .plan file next to the scenario, so every
process reads it the same way (free ports, 127.0.0.1 only). In real time, MAVProxy's `wp load`
uploads another mission to the leader while the swarm runs, and the followers follow it."""
from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
import time

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from agents.frames import geodetic_from_enu
from bridge.lab.autopilot_process import connect, start_autopilot, wait_msg
from bridge.runs.run_dir import load_record
from bridge.scenario.reader import load_scenario
from bridge.scenario.writer import scenario_toml
from bridge.swarm.ports import free_udp_port
from mavproxy_driver import MavProxy
from processes import alive
from sim.mission import DO_CHANGE_SPEED, NAV_WAYPOINT

pytestmark = pytest.mark.integration

FORMATION = [sys.executable, "-m", "bridge.cli"]
DURATION_S = 4.0
START = (0.0, 0.0, 5.0)  # the built-in mission scenario's leader start (ENU, m)
WAYPOINTS = [(4.0, 0.0, 5.0), (4.0, 3.0, 6.0)]  # the plan's waypoints (ENU, m)
SPEED_MPS = 2.0


def plan_file(origin) -> dict:
    """A QGroundControl plan: change speed, then the waypoints (relative altitudes, above the start)."""
    items = [{"type": "SimpleItem", "command": DO_CHANGE_SPEED, "frame": 2, "autoContinue": True,
              "params": [1, SPEED_MPS, -1, 0, 0, 0, 0]}]
    for x, y, z in WAYPOINTS:
        lat, lon, _ = geodetic_from_enu((x, y, 0.0), origin.lat_deg, origin.lon_deg, origin.alt_m)
        items.append({"type": "SimpleItem", "command": NAV_WAYPOINT, "frame": 3, "autoContinue": True,
                      "params": [0, 0.5, 0, None, lat, lon, z - START[2]], "AltitudeMode": 1})
    return {"fileType": "Plan", "version": 1, "groundStation": "QGroundControl",
            "mission": {"version": 2, "items": items, "plannedHomePosition": [origin.lat_deg, origin.lon_deg, 0]}}


@pytest.fixture(scope="module")
def scenario_file(tmp_path_factory):
    """The built-in mission scenario, shortened, its leader virtual in the file (so that
    --leader vehicle is what flies it), its mission a .plan beside it."""
    d = tmp_path_factory.mktemp("scenario")
    base = load_scenario("mission")
    (d / "leader.plan").write_text(json.dumps(plan_file(base.origin)))
    text = scenario_toml(dataclasses.replace(base, name="short-mission", swarm_id="short-mission",
                                             duration_s=DURATION_S, leader_kind="virtual"))
    head, _, rest = text.partition("\n[mission]\n")
    text = head + '\n[mission]\nplan = "leader.plan"\n' + rest.split("\n]\n", 1)[1]
    (d / "short.toml").write_text(text)
    return d / "short.toml"


def run(scenario, out, *args, timeout=300):
    return subprocess.run(FORMATION + ["run", str(scenario), "--port-base", "0", "--no-gcs", "--out", str(out),
                                       "--json", *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def lockstep_runs(scenario_file, tmp_path_factory):
    outs = []
    for n in range(2):
        out = tmp_path_factory.mktemp(f"lockstep{n}")
        proc = run(scenario_file, out, "--lockstep", "--leader", "vehicle")
        assert proc.returncode == 0, proc.stderr[-3000:]
        outs.append((out, json.loads(proc.stdout)))
    return outs


def test_the_mission_is_refused_with_a_virtual_leader(scenario_file, tmp_path):
    proc = run(scenario_file, tmp_path / "run", "--lockstep")
    assert proc.returncode != 0
    assert "mission" in proc.stderr and "--leader vehicle" in proc.stderr


def test_the_leader_flies_its_mission_and_the_followers_form_around_it(lockstep_runs):
    out, summary = lockstep_runs[0]
    record = load_record(out)
    moved = np.linalg.norm(record.leader_p_m[-1] - np.array(START))
    assert moved > 4.0, record.leader_p_m[-1]  # past the first waypoint, on to the second
    speed = np.linalg.norm(record.leader_v_mps, axis=1)
    assert 0.9 * SPEED_MPS < speed.max() < 1.2 * SPEED_MPS  # the plan's DO_CHANGE_SPEED
    err = np.linalg.norm(record.formation_error_m, axis=2)  # (K, N)
    assert np.all(err[record.t_s >= 2.0] < 0.05), err[record.t_s >= 2.0].max()  # formed, and kept while it moves
    assert max(summary["final_position_error_m"].values()) < 0.05
    log = (out / "vehicle0.log").read_text()
    assert "AUTO.LOITER -> AUTO.MISSION (commanded)" in log and "armed in AUTO.MISSION" in log
    assert "accepted setpoints 0" in log  # its agent sent no setpoint: the autopilot flew the mission
    assert "OFFBOARD" not in log
    pids = json.loads((out / "run.json").read_text())["pids"]
    assert len(pids) == 8 and not [p for p in pids if alive(p)]


def test_lockstep_reproduces_the_reference_simulator(lockstep_runs):
    _, summary = lockstep_runs[0]
    # The followers read the leader's state as float32 telemetry, the reference as float64: about 5e-6 m
    assert summary["max_deviation_from_reference_m"] < 1e-4


def test_two_lockstep_runs_write_the_same_logs(lockstep_runs):
    (a, _), (b, _) = lockstep_runs
    for name in [f"agent{k}.csv" for k in range(4)] + [f"vehicle{k}_truth.csv" for k in range(4)]:
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


# --- real time: a ground station flies the leader another mission while the swarm runs ------------
REALTIME_S = 25.0  # sim seconds of the real-time run: start-up, the plan, the new mission
# (frame, command, param1..4, ENU x, y or None, relative altitude): MAVProxy sends item 0 as it is
NEW_MISSION = [(2, DO_CHANGE_SPEED, 1, SPEED_MPS, -1, 0, None, 0.0),
               (3, NAV_WAYPOINT, 0, 0.5, 0, "nan", (0.0, -5.0), 0.0),  # 5 m south of the start
               (3, NAV_WAYPOINT, 3, 0.5, 0, "nan", (-2.0, -5.0), 0.0)]  # then 2 m west, and hold


def wpl_file(path, origin) -> None:
    """The new mission as MAVProxy's `wp load` reads it (QGC WPL 110: seq current frame command
    p1 p2 p3 p4 lat lon alt autocontinue; relative altitudes over home, the leader's start)."""
    rows = []
    for seq, (frame, command, p1, p2, p3, p4, xy, alt) in enumerate(NEW_MISSION):
        lat = lon = 0.0
        if xy is not None:
            lat, lon, _ = geodetic_from_enu((*xy, 0.0), origin.lat_deg, origin.lon_deg, origin.alt_m)
        rows.append((seq, int(seq == 0), frame, command, p1, p2, p3, p4, f"{lat:.8f}", f"{lon:.8f}", alt, 1))
    path.write_text("QGC WPL 110\n" + "".join("\t".join(str(v) for v in r) + "\n" for r in rows))


def _wait_rows(csv, rows: int, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if csv.exists() and csv.read_text().count("\n") - 1 > rows:
            return True
        time.sleep(0.2)
    return False


def test_in_real_time_a_ground_station_uploads_and_starts_another_mission_and_the_followers_follow(
        scenario_file, tmp_path):
    wpl_file(tmp_path / "new.txt", load_scenario("mission").origin)
    gcs_port = free_udp_port()
    out = tmp_path / "run"
    swarm = subprocess.Popen(FORMATION + ["run", str(scenario_file), "--realtime", "--leader", "vehicle",
                                          "--duration", str(REALTIME_S), "--port-base", "0",
                                          "--gcs", f"127.0.0.1:{gcs_port}", "--out", str(out), "--json"],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    mp = MavProxy(gcs_port, tmp_path, "--target-system", "1")  # the leader: label 0, system id 1
    try:
        assert _wait_rows(out / "agent0.csv", 300, 90), "the leader's agent did not start stepping"  # t > 3 s
        mp.send("wp load new.txt")
        assert mp.wait_for("Loaded 3 waypoints", 20) is not None, "".join(mp.seen[-20:])
        assert mp.wait_for("MISSION: ACCEPTED", 20) is not None, "".join(mp.seen[-20:])
        mp.send("long MISSION_START")
        assert mp.wait_for("waypoint 1", 20) is not None, "".join(mp.seen[-30:])
        stdout, stderr = swarm.communicate(timeout=120)
    finally:
        mp.close()
        if swarm.poll() is None:
            swarm.kill()
            swarm.wait(timeout=10)
    assert swarm.returncode == 0, stderr[-3000:]
    summary = json.loads(stdout)
    record = load_record(out)
    assert record.leader_p_m[-1][1] < -4.0, record.leader_p_m[-1]  # it flew the new mission, south
    assert max(summary["final_position_error_m"].values()) < 0.05, summary["machine"]
    log = (out / "vehicle0.log").read_text()
    assert log.count("-> AUTO.MISSION") >= 1 and "OFFBOARD" not in log and "accepted setpoints 0" in log
    inputs = json.loads((out / "agent0_inputs.json").read_text())
    assert inputs[0]["reengagements"] == 0


def test_the_leaders_autopilot_holds_the_scenarios_mission_and_a_ground_station_downloads_it(tmp_path):
    s = load_scenario("mission")
    ap = start_autopilot(str(tmp_path), vehicle=0, scenario="mission")
    conn = connect(int(ap.ports["gcs_port"]))
    try:
        assert wait_msg(conn, "HEARTBEAT", lambda m: m.get_srcSystem() == 1) is not None
        conn.mav.mission_request_list_send(1, 1, mavlink.MAV_MISSION_TYPE_MISSION)
        count = wait_msg(conn, "MISSION_COUNT", timeout=3.0)
        assert count is not None and count.count == len(s.mission)
        items = []
        for seq in range(count.count):
            conn.mav.mission_request_int_send(1, 1, seq, mavlink.MAV_MISSION_TYPE_MISSION)
            items.append(wait_msg(conn, "MISSION_ITEM_INT", lambda m, seq=seq: m.seq == seq, 3.0))
        conn.mav.mission_ack_send(1, 1, mavlink.MAV_MISSION_ACCEPTED, mavlink.MAV_MISSION_TYPE_MISSION)
    finally:
        conn.close()
        ap.stop()
    assert [m.command for m in items] == [i.command for i in s.mission]
    o = s.origin
    for m, item in zip(items, s.mission):
        if item.command == NAV_WAYPOINT:  # latitude and longitude about the origin, altitude AMSL
            lat, lon, alt = geodetic_from_enu(item.p_enu_m, o.lat_deg, o.lon_deg, o.alt_m)
            assert (m.x, m.y) == (round(lat * 1e7), round(lon * 1e7))
            assert m.frame == mavlink.MAV_FRAME_GLOBAL_INT and m.z == pytest.approx(alt)


def test_a_killed_and_restarted_leader_agent_catches_its_vehicle_up_and_the_swarm_forms_again(scenario_file, tmp_path):
    out = tmp_path / "run"
    proc = run(scenario_file, out, "--lockstep", "--leader", "vehicle", "--fault", "t=1 kill agent 0",
               "--fault", "t=2 restart agent 0")
    assert proc.returncode == 0, proc.stderr[-3000:]
    summary = json.loads(proc.stdout)
    n = int(round(DURATION_S * load_scenario("mission").outer_rate_hz))
    steps = np.loadtxt(out / "agent0.csv", delimiter=",", skiprows=1, usecols=0)
    assert steps.tolist() == list(range(n + 1))  # the replacement's catch-up rows, then its own steps
    record = load_record(out)
    assert np.linalg.norm(record.leader_p_m[-1] - np.array(START)) > 4.0  # the mission went on
    assert max(summary["final_position_error_m"].values()) < 0.05
    assert "accepted setpoints 0" in (out / "vehicle0.log").read_text()
    trust = (out / "agent1_trust.csv").read_text().splitlines()[1:]
    assert [row.split(",")[1:3] for row in trust] == [["0", "0"], ["0", "1"]]  # the leader dropped, taken back
