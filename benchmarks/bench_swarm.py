"""The swarm as processes (`formation run`): lockstep speed, and real-time timing.

    python benchmarks/bench_swarm.py [--realtime-duration 10]

Prints, for `paper` (3 followers) and for 10 followers on a generated connected topology:
lockstep sim seconds per wall second (stepping only, from the agents' step clocks), and in
real-time mode the outer-loop period jitter (p50, p99 of |period - nominal|), the share of
late steps (a period longer than 1.5 nominal), and the age of the neighbour estimates at the
moment they are used (p50, p99). Real time runs on this machine's 2 cores with every process.
"""
from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import generated_scenario, scenario_toml  # noqa: E402


def timings(run_dir: Path) -> list[np.ndarray]:
    out = []
    for f in sorted(run_dir.glob("agent*_timing.csv")):
        data = np.genfromtxt(f, delimiter=",", names=True)
        out.append(np.atleast_1d(data))
    return out


def run(scenario: str, mode: str, duration: float, out: Path) -> Path:
    cmd = [sys.executable, "-m", "bridge.cli", "run", scenario, f"--{mode}", "--duration", str(duration),
           "--port-base", "0", "--no-gcs", "--out", str(out), "--json"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=1800)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-2000:]}")
    return out


def lockstep_rate(run_dir: Path) -> float:
    rates = []
    for t in timings(run_dir):
        if len(t) > 10:
            rates.append((t["t_s"][-1] - t["t_s"][1]) / (t["wall_s"][-1] - t["wall_s"][1]))
    return min(rates)


def realtime_stats(run_dir: Path, nominal_s: float) -> dict:
    periods, ages = [], []
    for t in timings(run_dir):
        periods.append(np.diff(t["wall_s"]))
        ages.append(t["neighbour_age_s"][1:])
    p = np.concatenate(periods)
    a = np.concatenate(ages)
    a = a[a > 0]
    jitter = np.abs(p - nominal_s)
    return {"jitter_p50_ms": 1e3 * np.percentile(jitter, 50), "jitter_p99_ms": 1e3 * np.percentile(jitter, 99),
            "late_share": float(np.mean(p > 1.5 * nominal_s)),
            "age_p50_ms": 1e3 * np.percentile(a, 50) if a.size else float("nan"),
            "age_p99_ms": 1e3 * np.percentile(a, 99) if a.size else float("nan")}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--lockstep-duration", type=float, default=4.0)
    ap.add_argument("--realtime-duration", type=float, default=10.0)
    ap.add_argument("--followers", type=int, default=10)
    args = ap.parse_args()
    from bridge.scenario import load_scenario
    tmp = Path(tempfile.mkdtemp(prefix="bench_swarm_"))
    gen = generated_scenario(args.followers, np.random.default_rng(3))
    gen_path = tmp / f"generated{args.followers}.toml"
    gen_path.write_text(scenario_toml(gen))
    cases = [("paper", "paper"), (f"{args.followers} followers", str(gen_path))]
    nominal = 1.0 / load_scenario("paper").outer_rate_hz
    print(f"outer loop {1 / nominal:g} Hz; {tmp}")
    print(f"{'case':14} {'lockstep x RT':>14} {'jitter p50/p99 ms':>19} {'late':>7} {'nb age p50/p99 ms':>19}")
    for name, ref in cases:
        lock = lockstep_rate(run(ref, "lockstep", args.lockstep_duration, tmp / f"{name}-lockstep".replace(" ", "_")))
        rt = realtime_stats(run(ref, "realtime", args.realtime_duration, tmp / f"{name}-rt".replace(" ", "_")), nominal)
        print(f"{name:14} {lock:14.2f} {rt['jitter_p50_ms']:9.2f}/{rt['jitter_p99_ms']:<9.2f} {100 * rt['late_share']:6.1f}% "
              f"{rt['age_p50_ms']:9.2f}/{rt['age_p99_ms']:<9.2f}")


if __name__ == "__main__":
    main()
