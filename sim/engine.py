"""The one entry point that runs a whole scenario: ``simulate`` picks the compiled loop
(sim/engine_kernel.py, packed by sim/engine_pack.py) when it covers the scenario, else the
general loop (sim/reference.py ``ReferenceSimulator``); both give the same RunRecord
(docs/design/two-loops.md, tests/unit/test_engine_equality.py).

The compiled loop covers the paper's followers and leader (virtual or flown), both profiles and
both exchanges, every disturbance (wind, turbulence, plant ratios, rotor lag, quadratic drag,
sensor noise) and the network model (drops, delays, partitions, the neighbour trust). What it
does not cover falls back to the general loop, and ``engine_for`` says which one runs and why:
a user's controller (Python, hosted or its own), process faults (which the general loop refuses
with its own error) and a leader flying a mission.

Python runs before the run (packing) and after it (the record); in between the compiled loop
runs in spans of ``CHUNK_STEPS`` outer steps, with ``progress`` called after each.
"""
from __future__ import annotations

import dataclasses

from agents.follower_kernel import outer_step_kernel
from sim.engine_kernel import OK, run_steps
from sim.engine_pack import PackedRun
from sim.inner_kernel import advance_kernel
from sim.reference import WARM_UP_STEPS, ReferenceSimulator, RunRecord, load_kernels
from sim.scenario import Scenario

COMPILED, GENERAL = "compiled", "general"
CHUNK_STEPS = 250  # outer steps per call of the compiled loop (progress is reported between calls)
NOT_FINITE = "a message came out not finite (the general loop raises the error)"


def general_reason(s: Scenario) -> str | None:
    """Why the compiled loop does not cover the scenario (None: it does)."""
    if getattr(s, "mission", ()):
        return "the leader flies a mission"
    if not s.controllers.paper:
        return "a user's controller (Python) runs on a follower"
    if s.faults:
        return "process faults are scheduled"
    if not s.followers:
        return "no followers"
    return None


def engine_for(s: Scenario) -> str:
    """The loop ``simulate`` runs the scenario on: COMPILED or GENERAL."""
    return GENERAL if general_reason(s) else COMPILED


def n_records(s: Scenario, duration_s: float | None) -> int:
    """Outer steps recorded, as ReferenceSimulator.run counts them (the steps, and t = 0)."""
    duration = s.duration_s if duration_s is None else duration_s
    return int(round(duration / (1.0 / s.outer_rate_hz))) + 1


def run_compiled(s: Scenario, duration_s: float | None = None, progress=None) -> RunRecord | None:
    """The run on the compiled loop; None when a message came out not finite (the general loop
    then reproduces the error EstimateMessage raises)."""
    K = n_records(s, duration_s)
    packed = PackedRun(s, K, CHUNK_STEPS)
    args = packed.arguments()
    for k0 in range(0, K, CHUNK_STEPS):
        k1 = min(k0 + CHUNK_STEPS, K)
        if run_steps(k0, k1, *args) != OK:
            return None
        packed.drain_changes()
        if progress is not None:
            progress(k1, K)
    return packed.record()


def simulate(scenario: Scenario, duration_s: float | None = None, progress=None) -> RunRecord:
    """Run the scenario (for duration_s, default its own) on the compiled loop if it covers it,
    else on the general loop; ``record.extra["engine"]`` names the loop that ran and
    ``record.extra["engine_reason"]`` why it was the general one."""
    record = None
    reason = general_reason(scenario)
    if reason is None:
        record = run_compiled(scenario, duration_s, progress)
        reason = None if record is not None else NOT_FINITE
    if record is None:
        record = ReferenceSimulator(scenario).run(duration_s, progress)
    record.extra["engine"] = GENERAL if reason else COMPILED
    record.extra["engine_reason"] = reason  # why the general loop ran (None: the compiled loop did)
    return record


def load(scenario: Scenario) -> str:
    """Compile, or load from numba's cache, every kernel ``simulate`` runs for this scenario (a
    run of WARM_UP_STEPS outer steps on its loop: the compiled loop is typed by the scenario's
    arrays, which a short run of the same scenario has too); returns the loop's name."""
    engine = engine_for(scenario)
    short = WARM_UP_STEPS / scenario.outer_rate_hz
    if engine == COMPILED:
        run_compiled(scenario, short)
    else:
        load_kernels(dataclasses.replace(scenario, faults=()))
    return engine


def kernels_of(loop: str) -> tuple:
    """The numba dispatchers a loop compiles (their on-disk cache tells whether a first run will):
    the compiled loop is one kernel holding every other; the general loop's main two."""
    return (run_steps,) if loop == COMPILED else (outer_step_kernel, advance_kernel)
