"""The floor of a step: the swarm's processes and messages with no work between them.

    python benchmarks/bench_io_floor.py [--scenario paper] [--steps 4000] [--warmup 500]
                                        [--codecs] [--bus zenoh|udp] [--paced [HZ]]

Runs `bridge/lab/io_floor.py`'s floor of a lockstep run of SCENARIO: its processes (the
virtual leader, one agent and one autopilot per follower) step through the lockstep exchange
with no work between the messages. ``--codecs``: the real frames and payloads packed and
parsed too; ``--bus udp``: the estimates as plain UDP datagrams instead of over Zenoh;
``--paced [HZ]``: every step started by the wall clock at HZ (default the scenario's outer
rate), as in a real-time run.

Prints the stepping rate (x real time at the scenario's outer rate) and the CPU of each
process per step (getrusage: every thread of it) over --steps steps after --warmup, and how
idle the machine was and how much of its CPU time its host took (/proc/stat "steal": on a
shared virtual machine the figures move with it). Set beside `bench_step_anatomy.py`'s
figures of the real swarm it says how much of a step is the shape of the system (processes,
sockets, Zenoh) and how much is the work in it (docs/results/performance.md).
"""
from __future__ import annotations

import argparse
import json
import sys

from bridge.lab.io_floor import measure


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper")
    ap.add_argument("--steps", type=int, default=4000, help="steps measured")
    ap.add_argument("--warmup", type=int, default=500, help="steps before the measurement")
    ap.add_argument("--codecs", action="store_true", help="pack and parse the real frames and payloads")
    ap.add_argument("--bus", choices=("zenoh", "udp"), default="zenoh",
                    help="the estimates over Zenoh (the swarm's bus) or as plain UDP datagrams")
    ap.add_argument("--paced", type=float, nargs="?", const=0.0, metavar="HZ",
                    help="step by the wall clock, as in real time, at HZ (default: the scenario's outer rate); "
                         "else free-running")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args()
    r = measure(args.scenario, args.steps, args.warmup, args.codecs, args.bus, args.paced)
    if args.json:
        print(json.dumps(r))
        return
    what = ("real frames and payloads" if args.codecs else "bytes only") + f", estimates over {args.bus}" + (
        f", paced by the wall clock at {r['paced_hz']:g} Hz" if r["paced_hz"] else "")
    print(f"{r['scenario']}: the lockstep exchange alone ({what}), {r['steps']} steps: "
          f"{r['x_real_time']:.2f}x real time")
    print(f"CPU per step: total {r['cpu_total_per_step_us']:.0f} us; per vehicle (agent + autopilot, median) "
          f"{r['cpu_per_vehicle_step_us']:.0f} us")
    if "steal_pct" in r:
        print(f"the machine meanwhile: {r['idle_pct']:.0f}% idle, {r['steal_pct']:.0f}% taken by its host (steal)")
    for k, v in r["cpu_per_step_us"].items():
        print(f"  {k:12s} {v:7.1f} us")


if __name__ == "__main__":
    sys.exit(main())
