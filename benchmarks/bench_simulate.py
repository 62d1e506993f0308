"""Sim seconds per wall second of `formation simulate` (sim/engine.py: the compiled loop where it
covers the scenario), warm, on one core, each beside the kernels-alone limit it measures in the
same run.

    python benchmarks/bench_simulate.py [--repeat 3] [--json FILE]

Cases: `paper` (both profiles, and at an outer rate of 100 Hz) over 5 s, the built-in `paper`,
`swarm16` and `swarm50` over their full duration, and 10 and 30 followers on generated connected
topologies over 1 s. The limit: the scenario's kernels and nothing else, the follower's
outer_step_kernel for each follower and the inner loop's advance_kernel for each flown vehicle,
called in a compiled loop for the run's step count (``kernels_alone``: each follower on its
inbox as it stood at the start, stamped one step old, its vehicle flying its setpoints); the
share is the run's speed over the limit's (1.0: the loop costs nothing beyond its kernels), each
run timed beside its limit and the share the median of those pairs'. The limit's inboxes stand
still, so its observers settle sooner than a run's and take fewer powers: a share under 1.0
holds that difference as well as the loop's own cost. A fall in the share is the loop slowing
down around the kernels. Then what one step costs, piece by piece, in the general loop's
objects, and how fast the host itself ran meanwhile: a fixed compiled workload
(``probe_workload``, PROBE_POWERS powers of the C library, the kernels' main cost) timed before
each case. On a shared virtual machine its time can spread by tens of percent within a minute
with nothing else running here (the host's other guests); a figure that misses a target by less
than the spread printed is not a measured shortfall of the loop.
--json FILE also writes these figures, with the command, date, commit and machine
(benchmarks/results_data.py), for docs/results/engine.md.
"""
from __future__ import annotations

import argparse
import math
import statistics
import time
import timeit

import numba
import numpy as np
from results_data import Provenance

from agents.follower_kernel import O_ATT_D, O_THRUST, outer_step_kernel
from agents.leader import VirtualLeader
from bridge.scenario.reader import load_scenario
from sim.generator import SwarmRequest, generate
from sim.reference import ReferenceSimulator
from sim import engine
from sim.inner_kernel import S_TARGET, S_THRUST, advance_kernel
from sim.scenario import Scenario

CHECK_STEPS = 2  # steps of the limit's loop run first (its kernels loaded)
PROBE_POWERS = 2_000_000  # the host probe's workload: this many math.pow calls (some 40 ms)


@numba.njit
def probe_workload(n_powers):
    """A fixed compiled workload: n_powers powers (what the kernels spend most of their time on)."""
    total = 0.0
    for i in range(n_powers):
        total += math.pow(1.0 + i * 1e-9, 0.7)
    return total


def probe_ms() -> float:
    """The host probe's wall time [ms] now: PROBE_POWERS powers."""
    t0 = time.perf_counter()
    probe_workload(PROBE_POWERS)
    return (time.perf_counter() - t0) * 1e3


def generated_scenario(n_followers: int, rng: np.random.Generator, base: Scenario) -> Scenario:
    """n followers on a circle around the leader (`formation scenario new --followers N`: knn:2,
    one in five hearing the leader, the exchange chosen for the graph), seeded from rng."""
    req = SwarmRequest(n_followers, seed=int(rng.integers(2**31)), name=f"generated-{n_followers}")
    return generate(base, req)[0]


def run_wall_s(scenario: Scenario, duration_s: float) -> tuple[float, str]:
    """(wall s of one run, the loop that ran), warm, as `formation simulate` runs it."""
    t0 = time.perf_counter()
    name = engine.simulate(scenario, duration_s).extra["engine"]
    return time.perf_counter() - t0, name


@numba.njit
def kernels_alone(n_steps, n_inner, dt_s, fc, nbc, deg, fstate, rows, plans, memory, pipe, ic, istate, first_vehicle):
    """The kernels of a run and nothing else: per outer step every follower's outer_step_kernel
    (on its inbox as it stood at the start, stamped one step old as a run's is), its setpoint held
    by its vehicle, and every flown vehicle's advance_kernel of n_inner steps (a virtual leader's
    vehicle row unused; a flown leader's holds its start). Returns a checksum (so that nothing is optimised away)."""
    total = 0.0
    p = np.zeros(3)
    v = np.zeros(3)
    for k in range(n_steps):
        t = k * dt_s
        for i in range(fc.shape[0]):
            d = deg[i]
            for q in range(d):
                rows[i, q, 0] = t - dt_s  # the inbox one step old, as in a run (its values as they stood)
            x = istate[i + 1]
            for a in range(3):
                p[a] = x[a]
                v[a] = x[3 + a]
            out = outer_step_kernel(fc[i], nbc[i, :d], fstate[i], rows[i, :d], t, p, v, x[7], plans[i, :d],
                                    memory[i], pipe[i])
            for a in range(3):  # the setpoint held (a run's, but for the branch of each angle)
                x[S_TARGET + a] = out[O_ATT_D + a]
            x[S_THRUST] = out[O_THRUST]
            total += out[O_THRUST]
        for a in range(first_vehicle, istate.shape[0]):
            advance_kernel(ic[a], istate[a], n_inner)
    return total


def limit_arguments(scenario: Scenario) -> tuple:
    """kernels_alone's arrays after n_steps, from the general loop's objects at the start of a run
    (the followers' cores, their inboxes of the initial publications, the inner loops)."""
    sim = ReferenceSimulator(scenario)
    cores = sim.followers
    inbox = {0: sim.leader.message(-1, 0.0) if isinstance(sim.leader, VirtualLeader)
             else sim.leader.step(-1, 0.0, *sim.measured(0, 0)[:2]).message}
    inbox.update({c.label: c.initial_message(0.0, *sim.measured(c.label, 0)[:2]) for c in cores})
    n, d_max = len(cores), max(len(c.neighbour_labels) for c in cores)
    deg = np.array([len(c.neighbour_labels) for c in cores], dtype=np.int64)
    nbc = np.zeros((n, d_max, cores[0]._nbc.shape[1]))
    rows = np.zeros((n, d_max, cores[0]._rows.shape[1]))
    plans = np.zeros((n, d_max) + cores[0]._plans.shape[1:])
    for i, c in enumerate(cores):
        nbc[i, :deg[i]] = c._nbc
        rows[i, :deg[i]] = [inbox[j].row for j in c.neighbour_labels]
    labels = [0] + [c.label for c in cores]
    loops = [sim.inner.get(label, sim.inner[cores[0].label]) for label in labels]  # a virtual leader's row unused
    return (scenario.inner_steps_per_outer, 1.0 / scenario.outer_rate_hz, np.array([c._c for c in cores]), nbc, deg,
            np.array([c._state for c in cores]), rows, plans, np.array([c._memory for c in cores]),
            np.array([c._pipe for c in cores]), np.array([lp._constants for lp in loops]),
            np.array([lp._s for lp in loops]), 0 if 0 in sim.inner else 1)


def limit_wall_s(scenario: Scenario, duration_s: float) -> float:
    """Wall s of the scenario's kernels alone (the module docstring) over duration_s."""
    args = limit_arguments(scenario)
    kernels_alone(CHECK_STEPS, *args)
    t0 = time.perf_counter()
    kernels_alone(int(round(duration_s * scenario.outer_rate_hz)), *args)
    return time.perf_counter() - t0


def rate_and_limit(scenario: Scenario, duration_s: float, repeat: int) -> tuple[float, float, float, str]:
    """(sim s per wall s of the run, of its kernels alone, the share; the loop that ran), each the
    median of repeat. A run and its limit are timed in pairs, one after the other, and the share
    is the median of the pairs' shares: the host's speed moves over seconds (``probe_ms``), a
    pair is timed at one speed."""
    engine.load(scenario)
    runs, limits, shares, name = [], [], [], ""
    for _ in range(repeat):
        run_s, name = run_wall_s(scenario, duration_s)
        lim_s = limit_wall_s(scenario, duration_s)
        runs.append(run_s)
        limits.append(lim_s)
        shares.append(lim_s / run_s)
    return (duration_s / statistics.median(runs), duration_s / statistics.median(limits), statistics.median(shares),
            name)


def step_pieces(paper: Scenario) -> dict:
    """What one step costs in the general loop's objects (us): inner steps, a call of the outer
    period's inner steps, a follower's outer step through its Python core and its kernel alone."""
    sim = ReferenceSimulator(paper)
    sim.run(0.1)  # compiled kernels loaded
    loop = sim.inner[1]
    t0 = time.perf_counter()
    loop.advance(50000)
    inner_us = (time.perf_counter() - t0) / 50000 * 1e6
    n = paper.inner_steps_per_outer
    call_us = timeit.timeit(lambda: loop.advance(n), number=20000) / 20000 * 1e6
    core = sim.followers[1]
    inbox = {0: sim.leader.message(0, 0.0), **{c.label: c.initial_message(0.0, np.zeros(3), np.zeros(3))
                                               for c in sim.followers}}
    x = loop.state_vector
    outer_us = timeit.timeit(lambda: core.outer_step(0, 0.0, x[0:3], x[3:6], x[6:9], inbox), number=20000) / 20000 * 1e6
    kernel_args = (core._c, core._nbc, core._state, core._rows, 0.0, np.array(x[0:3]), np.array(x[3:6]), float(x[7]),
                   core._plans, core._memory, core._pipe)
    kernel_us = statistics.median(min(timeit.repeat(lambda: outer_step_kernel(*kernel_args), number=20000, repeat=5))
                                  / 20000 * 1e6 for _ in range(5))
    return {"inner_step_us": inner_us, "inner_call_us": call_us, "outer_step_us": outer_us, "outer_kernel_us": kernel_us,
            "inner_steps_per_call": n}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", metavar="FILE", help="also write the figures to FILE (JSON, for docs/results/)")
    args = ap.parse_args()
    prov = Provenance()
    paper = load_scenario("paper")
    t0 = time.perf_counter()
    engine.load(paper)
    first_s = time.perf_counter() - t0
    print(f"the loop's kernels in this process (numba loads them, or on a new machine compiles them): {first_s:.2f} s")
    rng = np.random.default_rng(7)
    cases = [("paper, ideal, 5 s", paper.with_overrides(profile="ideal"), 5.0),
             ("paper, realistic, 5 s", paper.with_overrides(profile="realistic"), 5.0),
             ("paper, ideal, outer 100 Hz, 5 s", paper.with_overrides(outer_rate_hz=100.0), 5.0)]
    for name in ("paper", "swarm16", "swarm50"):
        s = load_scenario(name)
        cases.append((f"{name} (built-in, {s.duration_s:g} s)", s, s.duration_s))
    for n in (10, 30):
        cases.append((f"generated {n} followers, realistic, 1 s", generated_scenario(n, rng, paper)
                      .with_overrides(profile="realistic"), 1.0))
    print(f"median of {args.repeat}; inner {paper.inner_rate_hz:g} Hz, outer {paper.outer_rate_hz:g} Hz unless said")
    print(f"{'case':40} {'loop':>9} {'sim s / wall s':>15} {'kernels alone':>14} {'share':>6}")
    rows, probes = [], []
    probe_workload(CHECK_STEPS)  # compiled
    for label, s, duration in cases:
        probes.append(probe_ms())
        r, limit, share, loop = rate_and_limit(s, duration, args.repeat)
        rows.append([label, loop, r, limit, share])
        print(f"{label:40} {loop:>9} {r:15.1f} {limit:14.1f} {share:6.2f}")
    pieces = step_pieces(paper)
    print(f"\nthe general loop's pieces: one inner step, one vehicle {pieces['inner_step_us']:.2f} us; one call of "
          f"{pieces['inner_steps_per_call']} steps {pieces['inner_call_us']:.1f} us; one follower's outer step through "
          f"its Python core {pieces['outer_step_us']:.1f} us, of which its kernel {pieces['outer_kernel_us']:.2f} us")
    probes.append(probe_ms())
    host = {"min": min(probes), "median": statistics.median(probes), "max": max(probes)}
    spread_pct = 100.0 * (host["max"] / host["min"] - 1.0)
    print(f"the host over this run: {PROBE_POWERS:,} powers took {host['min']:.1f}-{host['max']:.1f} ms (median "
          f"{host['median']:.1f}, {len(probes)} probes): the host's speed spread by {spread_pct:.0f}%")
    if args.json:
        tables = [
            {"name": "rates", "title": f"`formation simulate`'s loop, sim s per wall s, warm, one core (median of "
                                       f"{args.repeat}), beside its kernels alone",
             "columns": ["case", "loop", "sim s / wall s", "kernels alone", "share"], "rows": rows,
             "formats": {"sim s / wall s": ".1f", "kernels alone": ".1f", "share": ".2f"}},
            {"name": "steps", "title": "What one step costs in the general loop (sim/reference.py)",
             "columns": ["piece", "us"], "formats": {"us": ".2f"},
             "rows": [["one inner step, one vehicle (RK4, (36)-(38), differentiator)", pieces["inner_step_us"]],
                      [f"one call of {pieces['inner_steps_per_call']} inner steps", pieces["inner_call_us"]],
                      ["one outer step, one follower, through its Python core", pieces["outer_step_us"]],
                      ["of which the compiled outer_step_kernel", pieces["outer_kernel_us"]]]},
            {"name": "host", "title": f"The host's speed over the run: a fixed workload of {PROBE_POWERS:,} powers, "
                                      f"timed before each case and at the end",
             "columns": ["probes", "min ms", "median ms", "max ms", "spread %"],
             "formats": {"min ms": ".1f", "median ms": ".1f", "max ms": ".1f", "spread %": ".0f"},
             "rows": [[len(probes), host["min"], host["median"], host["max"], spread_pct]]},
        ]
        prov.write(args.json, tables, repeat=args.repeat, first_load_s=first_s,
                   rates={r[0]: r[2] for r in rows}, limits={r[0]: r[3] for r in rows}, host_probe_ms=probes, **pieces)


if __name__ == "__main__":
    main()
