"""Where a lockstep step's CPU goes, thread by thread: CPU and context switches per outer step.

    python benchmarks/bench_step_anatomy.py [--scenario paper] [--duration 40] [--window 5]
                                            [--realtime [--outer-rate HZ]]

Runs `formation run SCENARIO --lockstep` (or `--realtime`; every process real) and, from --settle wall seconds
after the launcher reports the swarm up, for --window seconds, reads /proc/PID/task/*/{stat,status} of every agent and
autopilot: per thread (the Python main thread, Zenoh's runtime threads rx-*, tx-*, net-*, acc-*,
app-*) the CPU [us] and the voluntary / involuntary context switches per outer step of the
swarm, and each process's total. Steps: the window times the run's stepping rate
(`stepping_x_real_time` of its summary, over the whole run; the window is in its middle; in real
time the window times the outer rate).
Threads that switch less than once in 20 steps (timers, the GC, idle pools) are left out of the
per-thread lines but counted in the totals.

Why it matters (docs/results/performance.md): in the swarm each piece of a step costs several times what
it costs in a warm loop of one process, because the swarm's processes outnumber the cores, switch
often and run cold. The number of wake-ups per step is the lever.
"""
from __future__ import annotations

import argparse
import glob
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from bridge.lab.run_processes import swarm_processes
from bridge.swarm.fork_server import SPAWN_MODES


def thread_counters(processes: dict[str, int]) -> dict[tuple[str, str], tuple[int, int, int]]:
    """(process, thread name) -> (voluntary switches, involuntary switches, CPU clock ticks),
    summed over the threads of that name."""
    out: dict[tuple[str, str], tuple[int, int, int]] = {}
    for role, pid in processes.items():
        for task in glob.glob(f"/proc/{pid}/task/*"):
            try:
                status = Path(task, "status").read_text()
                name = Path(task, "comm").read_text().strip()
                stat = Path(task, "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            vol = int(status.split("\nvoluntary_ctxt_switches:")[1].split()[0])
            invol = int(status.split("nonvoluntary_ctxt_switches:")[1].split()[0])
            ticks = int(stat[11]) + int(stat[12])
            a = out.get((role, name), (0, 0, 0))
            out[(role, name)] = (a[0] + vol, a[1] + invol, a[2] + ticks)
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--duration", type=float, help="sim seconds of the run, long enough to outlast the window "
                                                   "(default 40 lockstep, 12 real time)")
    ap.add_argument("--window", type=float, default=5.0, help="wall seconds measured")
    ap.add_argument("--settle", type=float, default=3.0, help="wall seconds from the swarm up to the window")
    ap.add_argument("--spawn", choices=SPAWN_MODES, default="fork", help="formation run --spawn")
    ap.add_argument("--realtime", action="store_true", help="a real-time run instead of lockstep")
    ap.add_argument("--outer-rate", type=float, help="formation run --outer-rate [Hz] (default: the scenario's)")
    args = ap.parse_args()
    mode = "realtime" if args.realtime else "lockstep"
    if args.duration is None:
        args.duration = 12.0 if args.realtime else 40.0
    out = Path(tempfile.mkdtemp(prefix="bench_anatomy_")) / "run"
    cmd = [sys.executable, "-m", "bridge.cli", "run", args.scenario, f"--{mode}", "--duration", str(args.duration),
           "--port-base", "0", "--no-gcs", "--out", str(out), "--json", "--spawn", args.spawn]
    if args.outer_rate is not None:
        cmd += ["--outer-rate", str(args.outer_rate)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    err_lines: list[str] = []
    up = threading.Event()

    def read_stderr() -> None:
        for line in proc.stderr:
            err_lines.append(line)
            if line.startswith("swarm up"):
                up.set()

    reader = threading.Thread(target=read_stderr, daemon=True)
    reader.start()
    try:
        if not up.wait(timeout=300):
            raise SystemExit("the swarm did not come up within 300 s:\n" + "".join(err_lines[-20:]))
        time.sleep(args.settle)  # engaged and stepping
        processes = swarm_processes(out)
        before = thread_counters(processes)
        time.sleep(args.window)
        after = thread_counters(processes)
        stdout = proc.communicate(timeout=600)[0]
        reader.join(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    stderr = "".join(err_lines)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{stderr[-3000:]}")
    summary = json.loads(stdout)
    outer_hz = summary["outer_rate_hz"]
    speed = 1.0 if args.realtime else summary["stepping_x_real_time"]
    steps = args.window * speed * outer_hz
    tick_us = 1e6 / os.sysconf("SC_CLK_TCK")
    print(f"{args.scenario}, {mode} at {speed:.2f}x real time ({outer_hz:g} Hz): "
          f"{steps:.0f} steps in the {args.window:g} s window; per outer step:")
    print(f"{'process':11} {'thread':16} {'voluntary':>9} {'involuntary':>11} {'CPU us':>7}")
    totals: dict[str, list[float]] = {}
    for (role, name), b in sorted(after.items()):
        a = before.get((role, name), (0, 0, 0))
        vol, invol, cpu = (b[0] - a[0]) / steps, (b[1] - a[1]) / steps, (b[2] - a[2]) * tick_us / steps
        t = totals.setdefault(role, [0.0, 0.0, 0.0])
        t[0], t[1], t[2] = t[0] + vol, t[1] + invol, t[2] + cpu
        if vol + invol >= 0.05:
            print(f"{role:11} {name:16} {vol:9.2f} {invol:11.2f} {cpu:7.0f}")
    for role, (vol, invol, cpu) in sorted(totals.items()):
        print(f"{role:11} {'all threads':16} {vol:9.2f} {invol:11.2f} {cpu:7.0f}")


if __name__ == "__main__":
    main()
