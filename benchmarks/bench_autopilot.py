"""CPU cost of the simulated autopilot, and how many run in real time on this machine.

1. Core only (in-process): CPU seconds per simulated second of ``Autopilot.step`` at the
   scenario inner rate (1 kHz), armed in hold (the plant integrated every step).
2. One `formation autopilot` process in real-time mode, armed in hold, default telemetry:
   its CPU time (utime + stime from /proc) per simulated (= wall) second.
3. Lockstep: outer steps per wall second one process makes when a pymavlink client
   drives it as fast as the handshake allows (setpoint -> telemetry -> next setpoint).
4. N real-time processes at once (N = 1, 2, 4, ...): the fraction of inner steps that were late
   (finished more than one outer period after their due time; the process counts them
   and writes the total to its state log on SIGTERM). Reports the largest N with < 1 %.

    python benchmarks/bench_autopilot.py [--duration 10] [--max 32] [--scenario paper]
"""
from __future__ import annotations

import argparse
import os
import re
import sys
import tempfile
import time

from pymavlink.dialects.v20 import common as mavlink

from bridge.lab.autopilot_process import command, connect, start_autopilot, wait_msg


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_core(scenario_name: str, sim_s: float = 5.0) -> float:
    from bridge.cli.autopilot import build_core
    from bridge.scenario.reader import load_scenario

    core = build_core(load_scenario(scenario_name), 1)
    core.arm()
    n = int(sim_s / core.dt_s)
    t0 = time.process_time()
    core.step(n)
    return (time.process_time() - t0) / sim_s


def start_armed(tmp: str, scenario: str, k: int):
    d = os.path.join(tmp, f"ap{k}")
    os.makedirs(d)
    ap = start_autopilot(d, vehicle=1, scenario=scenario)
    conn = connect(int(ap.ports["offboard_port"]))
    try:
        if wait_msg(conn, "HEARTBEAT", timeout=10) is None:  # the client learns where to send
            raise RuntimeError("no heartbeat")
        ack = command(conn, ap.sysid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, timeout=5)
        if ack is None or ack.result != mavlink.MAV_RESULT_ACCEPTED:
            raise RuntimeError("could not arm")
    except Exception:
        conn.close()
        ap.stop()
        raise
    return ap, conn


def late_fraction(ap) -> tuple[int, int]:
    ap.stop()
    text = open(os.path.join(ap.log_dir, "vehicle1.log")).read()
    m = re.findall(r"late steps (\d+)/(\d+)", text)
    late, total = (int(v) for v in m[-1])
    return late, total


def trial(n: int, duration_s: float, scenario: str) -> tuple[float, float]:
    """(late fraction, mean CPU per sim second) of n autopilots armed in hold for duration_s."""
    with tempfile.TemporaryDirectory() as tmp:
        running = []
        try:
            for k in range(n):
                running.append(start_armed(tmp, scenario, k))
            cpu0 = [cpu_seconds(ap.proc.pid) for ap, _ in running]
            t0 = time.monotonic()
            time.sleep(duration_s)
            wall = time.monotonic() - t0
            cpu = [cpu_seconds(ap.proc.pid) - c for (ap, _), c in zip(running, cpu0)]
        finally:
            results = []
            for ap, conn in running:
                conn.close()
                results.append(late_fraction(ap))
    late = sum(r[0] for r in results)
    total = sum(r[1] for r in results)
    return late / max(total, 1), sum(cpu) / len(cpu) / wall


def bench_lockstep(scenario: str, n_steps: int = 2000) -> tuple[float, float]:
    """(outer steps per wall second, sim seconds per wall second) of one lockstep autopilot."""
    import math

    with tempfile.TemporaryDirectory() as tmp:
        ap = start_autopilot(tmp, "--lockstep", vehicle=1, scenario=scenario)
        conn = connect(int(ap.ports["offboard_port"]))
        try:
            if wait_msg(conn, "HEARTBEAT", timeout=10) is None:
                raise RuntimeError("no heartbeat")
            conn.mav.param_request_read_send(ap.sysid, 1, b"MPC_THR_HOVER", -1)
            hover = wait_msg(conn, "PARAM_VALUE", timeout=3).param_value
            conn.mav.param_request_read_send(ap.sysid, 1, b"SIM_OUTER_HZ", -1)
            outer_hz = wait_msg(conn, "PARAM_VALUE", timeout=3).param_value
            q = [1.0, 0.0, 0.0, 0.0]
            for _ in range(10):
                conn.mav.set_attitude_target_send(0, ap.sysid, 1, 7, q, 0, 0, 0, hover)
                wait_msg(conn, "ATTITUDE_QUATERNION", lambda m: m.time_boot_ms == 0, timeout=3)
            command(conn, ap.sysid, mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0)
            command(conn, ap.sysid, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            t0 = time.monotonic()
            for k in range(n_steps):
                t_ms = int(round(k * 1000.0 / outer_hz))
                nxt = int(round((k + 1) * 1000.0 / outer_hz))
                conn.mav.set_attitude_target_send(t_ms, ap.sysid, 1, 7, q, 0, 0, 0, hover)
                if wait_msg(conn, "ATTITUDE_QUATERNION", lambda m: m.time_boot_ms == nxt, timeout=3) is None:
                    raise RuntimeError(f"lockstep stalled at step {k}")
            wall = time.monotonic() - t0
        finally:
            conn.close()
            ap.stop()
    assert math.isfinite(wall)
    return n_steps / wall, n_steps / outer_hz / wall


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=10.0, help="wall seconds per trial")
    p.add_argument("--max", type=int, default=32, help="largest swarm to try")
    p.add_argument("--scenario", default="paper")
    a = p.parse_args(argv)
    print(f"cores: {os.cpu_count()}, load average before start: {os.getloadavg()[0]:.2f} "
          "(other work on the machine lowers the real-time count)")
    core = bench_core(a.scenario)
    print(f"core only (Autopilot.step, armed hold, 1 kHz): {core * 1000:.1f} ms CPU per simulated second")
    steps_per_s, speed = bench_lockstep(a.scenario)
    print(f"lockstep, one process driven by a pymavlink client: {steps_per_s:.0f} outer steps per wall "
          f"second = {speed:.2f}x real time")
    late, cpu = trial(1, a.duration, a.scenario)
    print(f"one process, real time, armed hold, default telemetry: {cpu * 1000:.1f} ms CPU per simulated "
          f"second ({cpu * 100:.1f} % of a core), late steps {late * 100:.2f} %")
    best, n = 1 if late < 0.01 else 0, 2
    while n <= a.max:
        late, cpu = trial(n, a.duration, a.scenario)
        ok = late < 0.01
        print(f"{n:3d} processes: late steps {late * 100:6.2f} %, CPU per process {cpu * 100:5.1f} % of a core"
              f"  {'ok' if ok else 'TOO MANY'}")
        if not ok:
            break
        best = n
        n = n * 2 if n < 8 else n + 4
    print(f"RESULT: {best} autopilots run in real time with < 1 % of inner steps late "
          f"(tried up to {min(n, a.max)}, {a.duration:g} s each)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
