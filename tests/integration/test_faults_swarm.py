"""A swarm that degrades safely (docs/design/faults-network.md), with real processes: scheduled kills,
hangs and restarts, a degraded network and a lossy MAVLink link, hostile input. Free ports on
127.0.0.1; every PID is checked gone afterwards."""
from __future__ import annotations

import json
import math
import re
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bridge.runs.run_dir import first_failsafe_s, load_record

FORMATION = [sys.executable, "-m", "bridge.cli"]
DT = 0.004  # paper's outer step
COM_OF_LOSS_T = 1.0  # the autopilot's default offboard-loss timeout
KILL_LATENESS_S = 0.25  # real time: how long before a fault an overloaded agent's last setpoint may be
_LAST_SETPOINT = re.compile(r"failsafe: no offboard setpoint for [0-9.]+ s \(last at (?P<t>[-0-9.]+) s\)")


def last_setpoint_s(out: Path, label: int) -> float:
    """The sim time of the last setpoint vehicle ``label``'s autopilot took before its first
    offboard-loss failsafe, as its state log names it."""
    return float(_LAST_SETPOINT.search((out / f"vehicle{label}.log").read_text()).group("t"))


def assert_failsafe_after_last_setpoint(summary: dict, out: Path, label: int, fault_s: float) -> None:
    """The failsafe comes COM_OF_LOSS_T after the last setpoint the autopilot took (at the first
    outer tick past it), and that setpoint is the agent's last before the fault (real time: a
    loaded agent may run a few steps late, so it is at most KILL_LATENESS_S early; the
    autopilot's clock is the swarm's shifted by when it booted, which the summary corrects)."""
    last = last_setpoint_s(out, label)  # the autopilot's clock, as its log's failsafe time
    failsafe = first_failsafe_s(out / f"vehicle{label}.log")
    assert last + COM_OF_LOSS_T - 1e-9 <= failsafe <= last + COM_OF_LOSS_T + DT + 1e-9, (last, failsafe)
    to_swarm_s = summary["failsafe_s"][str(label)] - failsafe  # the summary's times are the swarm's
    assert fault_s - KILL_LATENESS_S <= last + to_swarm_s <= fault_s + 5 * DT, (last, to_swarm_s)


def start(tmp_path: Path, name: str, *args: str, mode: str = "--lockstep") -> tuple[subprocess.Popen, Path]:
    out = tmp_path / name
    proc = subprocess.Popen(FORMATION + ["run", "paper", mode, "--port-base", "0", "--no-gcs", "--out", str(out),
                                         "--json", *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    return proc, out


def finish(proc: subprocess.Popen, out: Path, timeout: float = 300) -> tuple[dict, Path]:
    try:
        stdout, stderr = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode in (0, 3), stderr[-3000:]
    summary = json.loads(stdout)
    assert summary["processes_left"] == 0
    return summary, out


def run(tmp_path: Path, name: str, *args: str, mode: str = "--lockstep", timeout: float = 300) -> tuple[dict, Path]:
    return finish(*start(tmp_path, name, *args, mode=mode), timeout=timeout)


def formation_errors(out: Path) -> tuple[np.ndarray, np.ndarray]:
    rec = load_record(out)
    return rec.t_s, np.linalg.norm(rec.formation_error_m, axis=2)  # (K,), (K, 3): followers 1, 2, 3


def trust_changes(out: Path, label: int) -> list[tuple[float, int, int]]:
    rows = (out / f"agent{label}_trust.csv").read_text().splitlines()[1:]
    return [(float(r.split(",")[0]), int(r.split(",")[1]), int(r.split(",")[2])) for r in rows]


def assert_reforms(t, e, by_s: float, band_m: float = 0.01) -> None:
    """Every follower is inside the band from by_s to the end of the run."""
    assert t[-1] > by_s
    late = t >= by_s
    assert (e[late] <= band_m).all(), (by_s, e[late].max(axis=0))


def assert_steps_follow_state_time(out: Path) -> None:
    """Every real-time step after the first is indexed by its state's time (|t - k dt| <= dt).
    A step on an old state (a late push) once took the next index, and the steps after it ran
    an index ahead: their messages failed every receiver's time check and the agent went
    unheard for 0.1 s or more (the neighbours dropped it from their sums)."""
    for path in sorted(out.glob("agent*_timing.csv")):
        rows = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
        k, t = rows[1:, 0], rows[1:, 1]
        ahead = np.abs(t - k * DT) > DT * (1 + 1e-6)
        assert not ahead.any(), f"{path.name}: steps {k[ahead][:5].astype(int).tolist()} off their state time"


def test_lockstep_kill_and_restart_of_an_agent_is_deterministic_and_the_formation_reforms(tmp_path):
    """Agent 2 killed at t = 6 s and restarted at t = 8 s, in lockstep, twice: its vehicle fails
    safe within COM_OF_LOSS_T plus a step, followers 1 and 3 drop it and keep their slots, take it
    back, and the formation re-forms; the two runs' logs are identical."""
    faults = ["--fault", "t=6 kill agent 2", "--fault", "t=8 restart agent 2", "--duration", "12.5"]
    runs = [start(tmp_path, name, *faults) for name in ("a", "b")]  # at once: lockstep does not mind the load
    (a, out_a), (b, out_b) = [finish(*r) for r in runs]
    assert 6.0 + COM_OF_LOSS_T <= a["failsafe_s"]["2"] <= 6.0 + COM_OF_LOSS_T + DT + 1e-9
    assert a["failsafe_s"]["1"] is None and a["failsafe_s"]["3"] is None and not a["failures"]
    for label in (1, 3):
        changes = trust_changes(out_a, label)
        assert [(j, trusted) for _, j, trusted in changes] == [(2, 0), (2, 1)], changes
        assert 6.0 < changes[0][0] <= 6.0 + 0.1 + 2 * DT and changes[1][0] >= 8.0
    t, e = formation_errors(out_a)
    during = (t >= 6.0) & (t < 8.0)
    assert e[during][:, [0, 2]].max() < 0.5  # followers 1 and 3 keep their slots
    assert_reforms(t, e, 12.0)  # 4 s after the restart (measured: inside 1 cm from 11.5 s)
    for name in ("agent0.csv", "agent1.csv", "agent2.csv", "agent3.csv", "agent1_trust.csv", "agent3_trust.csv"):
        assert (out_a / name).read_bytes() == (out_b / name).read_bytes(), name
    assert a["formation_settling_s"] == b["formation_settling_s"]


def test_real_time_kill_and_restart_of_an_agent_rejoins_the_flying_swarm(tmp_path):
    """The same in real time, with the real signals: SIGKILL at 6 s, a new process at 8 s that
    joins the flying swarm (its series goes on in agent2.csv) and re-engages its vehicle."""
    summary, out = run(tmp_path, "rt", "--fault", "t=6 kill agent 2", "--fault", "t=8 restart agent 2",
                       mode="--realtime")
    assert_failsafe_after_last_setpoint(summary, out, 2, 6.0)  # the kill is on the wall clock
    assert summary["failsafe_s"]["1"] is None and summary["failsafe_s"]["3"] is None and not summary["failures"]
    assert [f["done"] for f in summary["faults"]] == ["SIGKILL", "started a new process"]
    kill, restart = summary["faults"]  # recorded when done, on the swarm's clock: at the schedule
    assert kill["wall_t_s"] == pytest.approx(6.0, abs=0.1) and restart["wall_t_s"] == pytest.approx(8.0, abs=0.1)
    assert restart["ready_wall_t_s"] > restart["wall_t_s"]  # the new process up (it then joins)
    for label in (1, 3):
        assert [(j, trusted) for _, j, trusted in trust_changes(out, label)] == [(2, 0), (2, 1)]
    t, e = formation_errors(out)
    assert e[(t >= 6.0) & (t < 8.0)][:, [0, 2]].max() < 0.5
    assert_reforms(t, e, 18.0)  # measured under load: inside 1 cm from about 15 s
    assert "joining the swarm" in (out / "agent2-1.stderr").read_text()
    assert_steps_follow_state_time(out)


@pytest.mark.parametrize("mode", ["--lockstep", "--realtime"])
def test_an_agent_hung_for_2_s_is_dropped_reengages_and_the_formation_reforms(tmp_path, mode):
    """Agent 2 hung (SIGSTOP in real time, silent in lockstep) for 2 s at t = 6 s: followers 1
    and 3 stay within 0.5 m of their slots throughout; agent 2 notices on resuming that its
    vehicle left OFFBOARD and selects it again; the whole formation is back inside 1 cm within
    10 s of the resume."""
    summary, out = run(tmp_path, mode[2:], "--fault", "t=6 stop agent 2 for 2 s", "--duration", "18.5", mode=mode)
    assert_failsafe_after_last_setpoint(summary, out, 2, 6.0)  # the hang outlasts COM_OF_LOSS_T
    log = (out / "vehicle2.log").read_text()
    assert log.index("failsafe: no offboard setpoint") < log.rindex("OFFBOARD (commanded)")  # re-engaged
    t, e = formation_errors(out)
    assert e[t >= 6.0][:, [0, 2]].max() < 0.5
    assert_reforms(t, e, 8.0 + 10.0)
    assert summary["neighbour_changes"]["1"] >= 2 and summary["neighbour_changes"]["3"] >= 2
    if mode == "--realtime":
        assert_steps_follow_state_time(out)


def test_a_killed_autopilot_ends_its_agent_with_a_clear_error_and_the_others_fly_on(tmp_path):
    summary, out = run(tmp_path, "ap", "--fault", "t=1 kill autopilot 3", "--duration", "4", "--link-timeout", "2")
    assert summary["exit"] == "completed, with failed processes"
    failed = {f["process"]: f for f in summary["failures"]}
    assert set(failed) == {"agent3"} and "autopilot stopped answering" in failed["agent3"]["why"]
    t, e = formation_errors(out)
    assert t[-1] == pytest.approx(4.0) and np.isfinite(e[:, :2]).all()  # followers 1 and 2 flew to the end
    assert np.isnan(e[-1, 2])  # follower 3's series ends with its autopilot
    assert summary["neighbour_changes"]["1"] >= 1 and summary["neighbour_changes"]["2"] >= 1


def test_a_degraded_network_and_a_lossy_mavlink_link_still_reproduce_the_reference(tmp_path):
    """Bursty estimate loss, a partition of follower 3 and 10% loss on every agent-autopilot link,
    in lockstep: the lost setpoints and replies are recovered by resending, the network model acts
    on whole steps as in the reference simulator, and the run is the reference's."""
    summary, out = run(tmp_path, "net", "--net", "loss=0.2,burst=3,seed=5", "--partition", "1.0:1.5:3",
                       "--link-net", "loss=0.1,seed=2", "--duration", "2.5")
    assert summary["max_deviation_from_reference_m"] < 1e-3
    assert all(summary["messages_lost"][k] > 0 for k in ("1", "2", "3"))
    assert summary["neighbour_changes"]["3"] >= 2  # cut off and back
    resent = sum(json.loads((out / f"agent{k}_inputs.json").read_text())[0]["setpoints_resent"] for k in (1, 2, 3))
    assert resent > 0


def _agent_port(out: Path, label: int) -> tuple[int, str]:
    meta = json.loads((out / "run.json").read_text())
    return meta["offboard_ports"][str(label)], meta["zenoh_listen"][str(label)][0]


def test_hostile_input_to_the_agents_is_counted_and_dropped_and_the_swarm_flies_on(tmp_path):
    """While a lockstep swarm flies, garbage and forged MAVLink reach agent 1's port and forged
    estimate payloads (huge values, NaN, a step of 2**62, a time that is not its step's, wrong
    length) reach agent 2 on follower 1's key: every one is counted by reason and dropped, and the
    run still reproduces the reference."""
    import zenoh
    from pymavlink.dialects.v20 import common as mavlink

    from agents.messages import EstimateMessage
    from bridge.bus.wire import encode_estimate, estimate_key

    out = tmp_path / "fuzz"
    proc = subprocess.Popen(FORMATION + ["run", "paper", "--lockstep", "--port-base", "0", "--no-gcs", "--out",
                                         str(out), "--json", "--duration", "10"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 60
        while not ((out / "run.json").exists() and "zenoh_listen" in (out / "run.json").read_text()):
            assert time.monotonic() < deadline and proc.poll() is None
            time.sleep(0.1)
        port, _ = _agent_port(out, 1)
        _, endpoint = _agent_port(out, 2)
        while not (out / "agent1.csv").exists():
            time.sleep(0.05)
        sent = {"mavlink": 0, "zenoh": 0}
        mav = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)  # the right ids, from a foreign address
        bad_pos = mav.local_position_ned_encode(0, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav)
        zero_q = mav.attitude_quaternion_encode(0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0).pack(mav)
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as udp:
            for packet in (b"\x00garbage\xff" * 3, bad_pos, zero_q, b"\xfd\x09"):
                for _ in range(5):
                    udp.sendto(packet, ("127.0.0.1", port))
                    sent["mavlink"] += 1
        cfg = zenoh.Config()
        cfg.insert_json5("mode", '"peer"')
        cfg.insert_json5("connect/endpoints", json.dumps([endpoint]))
        cfg.insert_json5("scouting/multicast/enabled", "false")
        with zenoh.open(cfg) as session:
            key = estimate_key("paper", 1)
            z = np.zeros(3)
            good = encode_estimate(EstimateMessage(1, 5, 5 * DT, z, z, z, z, z, z, z))
            huge = bytearray(good)
            huge[22:30] = struct.pack("<d", 1e300)
            nan = bytearray(good)
            nan[30:38] = struct.pack("<d", math.nan)
            far = bytearray(good)
            far[6:14] = struct.pack("<q", 2 ** 62)
            far[14:22] = struct.pack("<d", 600.0)  # a plausible time, a step far from it
            future = encode_estimate(EstimateMessage(1, 250_000, 1000.0, z, z, z, z, z, z, z))
            # Forge once this session is linked with agent 2 (a message of agent 2 came: its
            # subscriptions are known here too), not after a fixed sleep: a fast run could end first.
            genuine = session.declare_subscriber(estimate_key("paper", 2), zenoh.handlers.RingChannel(1))
            while genuine.try_recv() is None:
                assert time.monotonic() < deadline and proc.poll() is None, "the forger never joined the mesh"
                time.sleep(0.01)
            for payload in (bytes(huge), bytes(nan), bytes(far), future, b"FMN\x01short"):
                for _ in range(4):
                    session.put(key, payload)
                    sent["zenoh"] += 1
            time.sleep(0.5)
        stdout, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err[-3000:]
    summary = json.loads(stdout)
    assert summary["max_deviation_from_reference_m"] < 1e-3 and summary["processes_left"] == 0
    link = json.loads((out / "agent1_inputs.json").read_text())[0]["telemetry_rejected"]
    assert sum(link.values()) >= sent["mavlink"], link
    dropped = json.loads((out / "agent2_inputs.json").read_text())[0]["dropped"]
    for reason in ("magnitude", "non_finite", "time", "future", "length"):
        assert dropped.get(reason, 0) >= 4, dropped
