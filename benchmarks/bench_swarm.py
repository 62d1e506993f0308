"""The swarm as processes (`formation run`), by size: lockstep speed, real-time timing, CPU per
vehicle-step, memory and settling, in one table (docs/results/performance.md).

    python benchmarks/bench_swarm.py [--sizes 3,10,16,32,50] [--lockstep-duration 12]
                                     [--realtime-duration 8] [--outer-rate 100] [--repeat 1]
                                     [--floor-steps 1000] [--json FILE]

Each size runs a built-in scenario: 3 followers `paper` (at its own 250 Hz), N followers
`swarmN` (generated: circle, 2 nearest each side, pipelined exchange) at --outer-rate. For
each, one lockstep run and one real-time run, every process real (Zenoh bus, MAVLink UDP):
- lockstep x RT: sim seconds per wall second while stepping (the slowest agent's step clock);
- late: the share of real-time outer periods longer than 1.5 nominal (all agents);
- age p50/p99: the age of the neighbour estimates when they are used, in real time [ms];
- CPU/veh-step: CPU of every child process (agents, autopilots, the leader) per outer step
  and per follower, in lockstep, over the middle of the run (start-up excluded) [us];
- agent+AP: the same without the leader's agent: a follower's agent plus its autopilot [us];
- PSS: the swarm's peak proportional resident set (shared pages counted once; the fork
  server's included) [MB], and the largest single agent's or autopilot's RSS [MB];
- settle: the lockstep run's formation settling time of the positions, worst follower and
  axis (1 cm) [s];
  "> D" if still outside the band at the end of the run;
- steal % L/RT: the share of the machine's CPU its host took during the lockstep and the
  real-time run (summary ``machine``, bridge/runs/host_load.py): on a shared virtual machine
  every figure beside it moves with it;
- floor, x floor: what the same swarm's processes and lockstep exchange cost with no work in
  them (`bench_io_floor.py --codecs`, --floor-steps steps, run right after; agent+AP per
  vehicle-step [us]), and the real swarm's agent+AP over it: the work our code adds, measured
  in the same stretch of the machine's load.
On this machine's 2 cores, real time with every process is CPU-bound beyond a few followers;
the figures say how far. They vary between runs of the same code (docs/results/performance.md): with --repeat N each size runs N times and every figure is the median,
with the range of lockstep speed and late steps beside it. --json FILE also writes the table
and every size's raw figures, with the command, date, commit and machine
(benchmarks/results_data.py; docs/results/performance.md renders it).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bridge.lab.io_floor import measure as measure_floor
from bridge.lab.run_processes import swarm_processes
from bridge.swarm.fork_server import SPAWN_MODES
from bridge.runs.run_dir import step_timings
from results_data import Provenance, finite


def timings(run_dir: Path) -> list[np.ndarray]:
    return [t for t in step_timings(run_dir) if t.size > 2]


def _children(out: Path) -> dict[int, bool]:
    """The run's agent and autopilot processes: pid -> whether it is the leader's agent (label 0)."""
    return {pid: role == "agent0" for role, pid in swarm_processes(out).items()}


def _fork_server(out: Path) -> int | None:
    """The PID of the run's fork server (bridge/swarm/fork_server.py), None with --spawn exec."""
    try:
        return json.loads((out / "run.json").read_text()).get("fork_server_pid")
    except (OSError, ValueError):
        return None


def _cpu_s(pid: int) -> float | None:
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _memory_kb(pid: int) -> tuple[int, int]:
    """(PSS, RSS) of a live process [kB]; zeros once it is gone."""
    try:
        text = Path(f"/proc/{pid}/smaps_rollup").read_text()
    except OSError:
        return 0, 0
    vals = {line.split(":")[0]: int(line.split()[1]) for line in text.splitlines()[1:] if line.split()[0] in ("Rss:", "Pss:")}
    return vals.get("Pss", 0), vals.get("Rss", 0)


def run_swarm(scenario: str, mode: str, duration_s: float, outer_hz: float | None, out: Path,
              spawn: str = "fork") -> dict:
    """One `formation run`, watched from /proc: returns its --json summary and the samples
    (monotonic time, CPU s of all children so far), peak PSS and peak single-process RSS [kB]."""
    cmd = [sys.executable, "-m", "bridge.cli", "run", scenario, f"--{mode}", "--duration", str(duration_s),
           "--port-base", "0", "--no-gcs", "--out", str(out), "--json", "--spawn", spawn]
    if outer_hz is not None:
        cmd += ["--outer-rate", str(outer_hz)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    cpu_last: dict[int, float] = {}
    leader: set[int] = set()
    samples, pss_peak, rss_peak, last_mem = [], 0, 0, 0.0
    while proc.poll() is None:
        pids = _children(out)
        leader.update(pid for pid, is_leader in pids.items() if is_leader)
        for pid in pids:
            c = _cpu_s(pid)
            if c is not None:
                cpu_last[pid] = c
        samples.append((time.monotonic(), sum(cpu_last.values()),
                        sum(c for pid, c in cpu_last.items() if pid not in leader)))
        if time.monotonic() - last_mem > 2.0 and pids:
            mem = [_memory_kb(pid) for pid in pids]
            server = _fork_server(out)  # it holds the pages its children share: its PSS is the swarm's too
            pss_peak = max(pss_peak, sum(m[0] for m in mem) + (_memory_kb(server)[0] if server else 0))
            rss_peak = max(rss_peak, max(m[1] for m in mem))
            last_mem = time.monotonic()
        time.sleep(0.25)
    stdout, stderr = proc.communicate()
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{stderr[-3000:]}")
    return {"summary": json.loads(stdout), "samples": np.array(samples), "pss_kb": pss_peak, "rss_kb": rss_peak}


def lockstep_figures(run: dict, out: Path, followers: int) -> dict:
    ts = timings(out)
    rate = min((t["t_s"][-1] - t["t_s"][1]) / (t["wall_s"][-1] - t["wall_s"][1]) for t in ts)
    # CPU per step over the middle of the stepping (start-up and shut-down excluded): steps from
    # the slowest agent's step clock (timing wall_s is time.monotonic, the samples' clock too).
    slow = min(ts, key=lambda t: (t["t_s"][-1] - t["t_s"][1]) / (t["wall_s"][-1] - t["wall_s"][1]))
    w0, w1 = slow["wall_s"][1], slow["wall_s"][-1]
    a, b = w0 + 0.2 * (w1 - w0), w0 + 0.9 * (w1 - w0)
    s = run["samples"]
    cpu_a, cpu_b = np.interp([a, b], s[:, 0], s[:, 1])
    veh_a, veh_b = np.interp([a, b], s[:, 0], s[:, 2])
    steps_a, steps_b = np.interp([a, b], slow["wall_s"], slow["step"])
    cpu_us = 1e6 * (cpu_b - cpu_a) / max(steps_b - steps_a, 1.0) / followers
    vehicle_us = 1e6 * (veh_b - veh_a) / max(steps_b - steps_a, 1.0) / followers
    settle = run["summary"]["formation_settling_s"]
    worst = max(max(v[:3]) if all(x is not None for x in v[:3]) else float("inf") for v in settle.values())  # positions
    return {"rate": rate, "cpu_us": cpu_us, "vehicle_us": vehicle_us, "settle_s": worst, "pss_mb": run["pss_kb"] / 1024,
            "rss_mb": run["rss_kb"] / 1024, "steal_pct": steal_pct(run)}


def steal_pct(run: dict) -> float:
    """The share of the machine's CPU its host took during the run (summary ``machine``) [%]."""
    machine = run["summary"].get("machine")
    return float(machine["steal_pct"]) if machine else float("nan")


def realtime_figures(run: dict, out: Path, nominal_s: float) -> dict:
    periods, ages = [], []
    for t in timings(out):
        periods.append(np.diff(t["wall_s"]))
        ages.append(t["neighbour_age_s"][1:])
    p, a = np.concatenate(periods), np.concatenate(ages)
    a = a[a > 0]
    return {"late": float(np.mean(p > 1.5 * nominal_s)), "steal_pct": steal_pct(run),
            "age_p50_ms": 1e3 * np.percentile(a, 50) if a.size else float("nan"),
            "age_p99_ms": 1e3 * np.percentile(a, 99) if a.size else float("nan")}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="3,10,16,32,50", help="follower counts (3 is `paper`, N is swarmN)")
    ap.add_argument("--lockstep-duration", type=float, default=12.0, help="sim seconds of each lockstep run")
    ap.add_argument("--realtime-duration", type=float, default=8.0, help="sim seconds of each real-time run")
    ap.add_argument("--outer-rate", type=float, default=100.0, help="outer rate [Hz] of the generated swarms")
    ap.add_argument("--no-realtime", action="store_true")
    ap.add_argument("--repeat", type=int, default=1, help="runs per size; figures are their medians")
    ap.add_argument("--spawn", choices=SPAWN_MODES, default="fork",
                    help="formation run --spawn: children forked from one server, or each a new interpreter")
    ap.add_argument("--floor-steps", type=int, default=1000,
                    help="steps of each size's floor run (bench_io_floor.py --codecs); 0: none")
    ap.add_argument("--json", metavar="FILE", help="also write the table to FILE (JSON, for docs/results/)")
    args = ap.parse_args()
    prov = Provenance()
    rows, raw = [], {}
    from bridge.scenario.reader import load_scenario
    tmp = Path(tempfile.mkdtemp(prefix="bench_swarm_"))
    print(f"{os.cpu_count()} cores; run directories under {tmp}")
    print(f"{'followers':>9} {'scenario':9} {'Hz':>4} {'lockstep xRT':>12} {'late':>7} {'age p50/p99 ms':>15} "
          f"{'CPU/veh-step us':>15} {'agent+AP us':>11} {'PSS MB':>7} {'max RSS MB':>10} {'settle s':>8} "
          f"{'steal % L/RT':>12} {'floor us':>8} {'x floor':>7}", flush=True)
    for n in (int(x) for x in args.sizes.split(",")):
        name = "paper" if n == 3 else f"swarm{n}"
        rate_hz = None if n == 3 else args.outer_rate
        nominal = 1.0 / (rate_hz or load_scenario(name).outer_rate_hz)
        locks, rts = [], []
        for r in range(max(args.repeat, 1)):
            lock_dir = tmp / f"{name}-lockstep-{r}"
            locks.append(lockstep_figures(run_swarm(name, "lockstep", args.lockstep_duration, rate_hz, lock_dir, args.spawn),
                                          lock_dir, n))
            if args.no_realtime:
                continue
            rt_dir = tmp / f"{name}-realtime-{r}"
            try:
                rts.append(realtime_figures(run_swarm(name, "realtime", args.realtime_duration, rate_hz, rt_dir, args.spawn),
                                            rt_dir, nominal))
            except SystemExit as exc:  # an overloaded real-time swarm may not even get every agent stepping
                print(f"  real time, {name}: the run failed: {str(exc).splitlines()[-1][:200]}", flush=True)
        lock = _median(locks)
        floor_us = measure_floor(name, args.floor_steps, 200, codecs=True, outer_rate_hz=rate_hz)[
            "cpu_per_vehicle_step_us"] if args.floor_steps > 0 else float("nan")
        rt = _median(rts) if rts else {"late": float("nan"), "age_p50_ms": float("nan"), "age_p99_ms": float("nan"),
                                       "steal_pct": float("nan")}
        settle = f"{lock['settle_s']:8.2f}" if np.isfinite(lock["settle_s"]) else f"{'> ' + format(args.lockstep_duration, 'g'):>8}"
        print(f"{n:9d} {name:9} {1 / nominal:4.0f} {lock['rate']:12.2f} {100 * rt['late']:6.1f}% "
              f"{rt['age_p50_ms']:7.1f}/{rt['age_p99_ms']:<7.1f} {lock['cpu_us']:15.0f} {lock['vehicle_us']:11.0f} {lock['pss_mb']:7.0f} "
              f"{lock['rss_mb']:10.0f} {settle} {lock['steal_pct']:5.1f}/{rt['steal_pct']:<5.1f} {floor_us:8.0f} "
              f"{lock['vehicle_us'] / floor_us:7.2f}", flush=True)
        rows.append(table_row(n, name, 1 / nominal, lock, rt, floor_us, args.lockstep_duration))
        raw[name] = {"lockstep": [_finite_figures(x) for x in locks], "realtime": [_finite_figures(x) for x in rts],
                     "floor_us": finite(floor_us)}
        if len(locks) > 1:
            rates, lates = [x["rate"] for x in locks], [100 * x["late"] for x in rts]
            print(f"{'':9} medians of {len(locks)} runs: lockstep xRT {min(rates):.2f}-{max(rates):.2f}"
                  + (f", late {min(lates):.1f}-{max(lates):.1f}% over {len(rts)} real-time runs" if rts else ""),
                  flush=True)


    if args.json:
        prov.write(args.json, [{"name": "swarm-by-size", "title": f"medians of {max(args.repeat, 1)} run(s) per size",
                                "columns": TABLE_COLUMNS, "rows": rows, "null": "-", "formats": TABLE_FORMATS}],
                   sizes=raw, lockstep_duration_s=args.lockstep_duration, realtime_duration_s=args.realtime_duration)


TABLE_COLUMNS = ["followers", "scenario", "Hz", "lockstep x", "late steps, real time %", "estimate age p50 ms",
                 "estimate age p99 ms", "CPU per vehicle-step us", "agent+AP us", "PSS MB", "max RSS MB",
                 "formation settles s", "floor us", "x floor"]
TABLE_FORMATS = {"Hz": ".0f", "lockstep x": ".2f", "late steps, real time %": ".1f", "estimate age p50 ms": ".1f",
                 "estimate age p99 ms": ".1f", "CPU per vehicle-step us": ".0f", "agent+AP us": ".0f",
                 "PSS MB": ".0f", "max RSS MB": ".0f", "formation settles s": ".2f", "floor us": ".0f",
                 "x floor": ".2f"}


def table_row(n: int, name: str, rate_hz: float, lock: dict, rt: dict, floor_us: float, duration_s: float) -> list:
    """One size's row of the results table (None where a figure is missing: never settled, no run)."""
    settle = finite(lock["settle_s"])
    return [n, name, rate_hz, finite(lock["rate"]), finite(100 * rt["late"]), finite(rt["age_p50_ms"]),
            finite(rt["age_p99_ms"]), finite(lock["cpu_us"]), finite(lock["vehicle_us"]), finite(lock["pss_mb"]),
            finite(lock["rss_mb"]), settle if settle is not None else f"> {duration_s:g}", finite(floor_us),
            finite(lock["vehicle_us"] / floor_us)]


def _finite_figures(figures: dict) -> dict:
    """A run's figures for JSON: None for NaN and infinity."""
    return {k: finite(v) for k, v in figures.items()}


def _median(figures: list[dict]) -> dict:
    """Each figure's median over runs (NaN stays NaN if any run has it)."""
    return {k: float(np.median([f[k] for f in figures])) for k in figures[0]}


if __name__ == "__main__":
    main()
