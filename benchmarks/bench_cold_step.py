"""What the same piece of a step costs when the process slept before it, on this machine.

    python benchmarks/bench_cold_step.py [--gaps-ms 0,0.2,1,4,10,20] [--repeats 300]

One process, nothing else of the swarm running. The piece is what a `paper` follower's agent
does with its messages in one outer step, in Python, warm or not: decode its neighbours'
estimate payloads (`bridge/bus/wire.py`), parse its autopilot's state datagram and pack
its SET_ATTITUDE_TARGET (`bridge/mavlink/frames.py`), the outer step of follower 1 (observer,
position law, (34): `agents/follower.py`, compiled) and encode its own estimate. It is run
back to back (gap 0: every cache warm, as in a benchmark loop) and after sleeping GAP ms each
time (as every process of a real-time swarm does between its steps: 4 ms at 250 Hz, 10 ms at
100 Hz). Prints the median wall time and thread CPU of one piece per gap (the kernel leaves the host's
steal out of a thread's CPU time), the share of the machine's time its host took meanwhile,
and a small arithmetic loop's beside it (little code, little data: how much of the rise is the clock of
the core rather than the state the piece left in caches and predictors).

Why it matters (docs/results/performance.md): a real-time swarm's processes sleep between their
steps, and `bench_io_floor.py --paced` shows a step's cost rising with no work in it at all. A
rise here, in one process, is the machine's, not the swarm's.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time

from bridge.mavlink import frames as mf
from bridge.nodes.agent import build_core
from bridge.bus.wire import decode_estimate, encode_estimate
from bridge.runs.host_load import cpu_ticks, shares_pct
from bridge.lab.samples import first_message
from bridge.scenario.reader import load_scenario


def make_piece(scenario_name: str = "paper", label: int = 1):
    """A callable doing one outer step's message work of follower ``label`` (see the docstring)."""
    s = load_scenario(scenario_name)
    core = build_core(s, label)
    dt = 1.0 / s.outer_rate_hz
    initial = {j: first_message(s, j) for j in core.neighbour_labels}
    payloads = [encode_estimate(m) for m in initial.values()]
    p, v = s.vehicle(label).initial.p_enu_m, s.vehicle(label).initial.v_enu_mps
    state = (mf.frame(32, mf.local_position_ned_payload(0, p[1], p[0], -p[2], v[1], v[0], -v[2]), 1, label, 1)
             + mf.frame(31, mf.attitude_quaternion_payload(0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), 2, label, 1))
    step = [0]

    def piece() -> None:
        k = step[0] = step[0] + 1
        inbox = {m.label: m for m in map(decode_estimate, payloads)}
        mf.parse_datagram(state)
        out = core.outer_step(k, k * dt, p, v, (0.0, 0.0, 0.0), inbox)
        mf.frame(82, mf.set_attitude_target_payload(int(k * dt * 1000), label, 1, 0b00000111, (1.0, 0.0, 0.0, 0.0),
                                                    0.0, 0.0, 0.0, 0.5), k & 0xFF, 255, 190)
        encode_estimate(out.message)

    return piece


def spin() -> int:
    x = 0
    for i in range(1000):
        x += i
    return x


def timed(fn, gap_s: float, repeats: int) -> tuple[float, float]:
    """Median wall and thread-CPU time of one call [us], each call after sleeping gap_s."""
    wall, cpu = [], []
    for _ in range(repeats):
        if gap_s:
            time.sleep(gap_s)
        w, c = time.perf_counter_ns(), time.thread_time_ns()
        fn()
        cpu.append(time.thread_time_ns() - c)
        wall.append(time.perf_counter_ns() - w)
    return statistics.median(wall) / 1e3, statistics.median(cpu) / 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--gaps-ms", default="0,0.2,1,4,10,20", help="sleeps before each call, comma-separated [ms]")
    ap.add_argument("--repeats", type=int, default=300, help="calls per gap (gap 0: ten times as many)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    gaps_ms = [float(g) for g in args.gaps_ms.split(",")]
    piece = make_piece()
    for _ in range(2000):  # compile and warm everything once
        piece()
        spin()
    rows = []
    for gap_ms in gaps_ms:
        n = args.repeats * (10 if gap_ms == 0 else 1)
        before = cpu_ticks()
        pw, pc = timed(piece, gap_ms / 1e3, n)
        sw, _ = timed(spin, gap_ms / 1e3, n)
        rows.append({"gap_ms": gap_ms, "piece_wall_us": round(pw, 1), "piece_cpu_us": round(pc, 1),
                     "loop_wall_us": round(sw, 1), **(shares_pct(before, cpu_ticks()) or {})})
    if args.json:
        print(json.dumps({"rows": rows}))
        return
    base = rows[0] if rows and rows[0]["gap_ms"] == 0 else None
    print("one follower step's message work (decode 3 estimates, parse the state, outer step, pack the setpoint,")
    print("encode the estimate), one process, medians:")
    print(f"{'gap ms':>7} {'wall us':>8} {'CPU us':>8} {'x warm':>7} {'loop us':>8} {'x warm':>7} {'steal %':>8}")
    for r in rows:
        xs = (f"{r['piece_wall_us'] / base['piece_wall_us']:7.2f}", f"{r['loop_wall_us'] / base['loop_wall_us']:7.2f}") \
            if base else ("", "")
        print(f"{r['gap_ms']:7g} {r['piece_wall_us']:8.1f} {r['piece_cpu_us']:8.1f} {xs[0]} {r['loop_wall_us']:8.1f} "
              f"{xs[1]} {r.get('steal_pct', float('nan')):8.1f}")


if __name__ == "__main__":
    sys.exit(main())
