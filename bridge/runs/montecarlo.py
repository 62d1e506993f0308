"""A Monte Carlo study: N runs of one scenario from perturbed initial states, each reduced to its
metrics (bridge/runs/montecarlo_stats.py), spread over this machine's cores or a Dask cluster.

Run i has the seed ``run_seed(seed, i)`` (sim/perturbation.py). That seed draws its perturbation,
and is its disturbance seed (turbulence, sensor noise: ``--seed`` of every command) and, with
``--net``, its network seed; so `formation simulate SCENARIO --seed <run seed>` with the study's
options and spreads (``StudySpec.replay_argv``) runs the same scenario alone. A run's numbers
depend on its index alone: the same study gives the same rows whatever the number of jobs and
wherever they run.

Fan-out: the kernels are compiled or loaded (sim/engine.py ``load``) once, in this
process, before the runs start; local workers are then forked from it (they inherit the loaded
kernels), a Dask worker loads them once, with its first batch. The runs go out in contiguous
batches, BATCHES_PER_JOB per job, not one task per run.
"""
from __future__ import annotations

import functools
import multiprocessing
import os
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass, field

from agents.controller import ControllerError
from bridge.runs.montecarlo_stats import perturbation_columns, run_metrics
from bridge.runs.report import observer_bound_s, summarize
from bridge.scenario.flags import override_flags
from bridge.scenario.overrides import apply_overrides, parse_channel_spec
from bridge.scenario.reader import load_scenario
from sim import engine
from sim.perturbation import Spread, perturbed, run_seed
from sim.scenario import Scenario

BATCHES_PER_JOB = 4  # batches per worker: short enough tails, few enough tasks
# (flag, Spread field, metavar, help): the spread options of `formation montecarlo` and, for the
# replay of one run, of `formation simulate` (bridge/cli/spread_args.py builds both from it).
SPREAD_OPTIONS = (
    ("--spread-position-m", "position_m", "S", "standard deviation of the followers' initial position, m per axis"),
    ("--spread-velocity-mps", "velocity_mps", "S", "standard deviation of the followers' initial velocity, m/s per axis"),
    ("--spread-observer-m", "observer_m", "S",
     "standard deviation of the followers' observers' initial position estimate, m per axis"),
)
_loaded_in_process: set = set()  # the studies whose kernels this process has loaded


def spread_flags(spread: Spread) -> list[str]:
    """The flags that give this spread (none for a zero part)."""
    argv = []
    for flag, name, _, _ in SPREAD_OPTIONS:
        if getattr(spread, name):
            argv += [flag, repr(getattr(spread, name))]
    return argv


def with_network_seed(spec_text: str, seed: int) -> str:
    """A --net SPEC with its seed set to ``seed`` (its other values as given)."""
    values = {**parse_channel_spec(spec_text), "seed": int(seed)}
    return ",".join(f"{k}={v}" for k, v in values.items())


@functools.lru_cache(maxsize=8)
def _loaded(name: str) -> Scenario:
    """The scenario as read, once per process (a Scenario is immutable: each run's overrides make
    a copy); reading it is a tenth of a short run."""
    return load_scenario(name)


@dataclass(frozen=True)
class StudySpec:
    """What a study runs: the scenario (a built-in name or a file every worker can read), the
    number of runs, the spread, the study's seed, and the other options as
    ``apply_overrides`` takes them (as ``(key, value)`` pairs; no ``seed``: each run has its own)."""

    scenario: str
    runs: int
    spread: Spread = Spread()
    seed: int = 0
    overrides: tuple = field(default=())

    def __post_init__(self) -> None:
        if isinstance(self.runs, bool) or not isinstance(self.runs, int) or self.runs < 1:
            raise ValueError(f"runs must be a positive integer, got {self.runs!r}")
        run_seed(self.seed, 0)  # the seed is checked here, not in the first worker
        if "seed" in dict(self.overrides):
            raise ValueError("a study's runs have their own seeds: give the study's seed as StudySpec.seed")

    def seed_of(self, index: int) -> int:
        return run_seed(self.seed, index)

    def run_overrides(self, index: int) -> dict:
        """The overrides of run ``index``: the study's options, its seed, and its network seed."""
        seed = self.seed_of(index)
        out = {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.overrides}
        out["seed"] = seed
        if out.get("net"):
            out["net"] = with_network_seed(out["net"], seed)
        return out

    def scenario_of(self, index: int):
        """Run ``index``'s scenario, as `formation simulate` builds it from the replay's flags,
        and its perturbation."""
        return perturbed(apply_overrides(_loaded(self.scenario), self.run_overrides(index)), self.spread)

    def replay_argv(self, index: int) -> list[str]:
        """The `formation simulate` command that runs run ``index`` alone."""
        return ["formation", "simulate", self.scenario, *override_flags(self.run_overrides(index)),
                *spread_flags(self.spread)]


def run_one(s: Scenario):
    """One run, to the scenario's duration, on the engine (sim/engine.py: the compiled loop when
    it covers the scenario, else the general loop)."""
    return engine.simulate(s)


def run_index(spec: StudySpec, index: int) -> dict:
    """Run ``index`` of the study: its seed, its perturbation and its metrics (a run whose
    controller fails has its ``error`` and no metrics)."""
    s, drawn = spec.scenario_of(index)
    row = {"index": index, "seed": spec.seed_of(index), **perturbation_columns(drawn)}
    wall0 = time.perf_counter()
    try:
        record = run_one(s)
    except ControllerError as exc:
        return {**row, "error": str(exc).splitlines()[0]}
    wall = time.perf_counter() - wall0
    bound = {str(f.label): float(b.max()) for f, b in zip(s.followers, observer_bound_s(s))}
    metrics = run_metrics(summarize(record, wall, with_bounds=False), bound)
    return {**row, **metrics, "wall_s": wall, "error": None}


def load_study_kernels(spec: StudySpec) -> float:
    """Compile or load the kernels of the study's runs in this process, once; the seconds it took
    (0 if already loaded)."""
    if spec in _loaded_in_process:
        return 0.0
    t0 = time.perf_counter()
    engine.load(spec.scenario_of(0)[0])
    _loaded_in_process.add(spec)
    return time.perf_counter() - t0


def run_batch(spec: StudySpec, start: int, stop: int) -> list[dict]:
    """Runs start .. stop - 1 (a worker's task)."""
    load_study_kernels(spec)
    return [run_index(spec, i) for i in range(start, stop)]


def batches(runs: int, jobs: int) -> list[tuple[int, int]]:
    """[start, stop) of each batch: contiguous, BATCHES_PER_JOB per job (fewer for few runs)."""
    count = max(1, min(runs, jobs * BATCHES_PER_JOB))
    edges = [runs * b // count for b in range(count + 1)]
    return [(a, b) for a, b in zip(edges, edges[1:]) if b > a]


def default_jobs() -> int:
    return os.cpu_count() or 1


@dataclass
class StudyResult:
    rows: list[dict]  # one per run, in index order
    wall_s: float  # from the first run's start to the last run's end (the kernels' load apart)
    compile_s: float  # loading or compiling the kernels, before the runs
    jobs: int
    where: str  # "local" or the Dask scheduler's address


def run_study(spec: StudySpec, jobs: int | None = None, dask: str | None = None, progress=None) -> StudyResult:
    """Every run's row, in index order. jobs: local processes (default: the cores); dask: the
    address of a Dask scheduler to spread the batches over instead. progress(done, total) after
    each batch. Raises ScenarioError before any run if the scenario or an option is wrong."""
    jobs = default_jobs() if jobs is None else jobs
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise ValueError(f"jobs must be a positive integer, got {jobs!r}")
    compile_s = load_study_kernels(spec)  # also checks the scenario and the options, here
    t0 = time.perf_counter()
    rows: list[dict] = []
    if dask:
        from bridge.runs.cluster import run_on_dask

        work = batches(spec.runs, jobs)
        for _, future in run_on_dask(dask, run_batch, [(spec, a, b) for a, b in work]):
            rows += future.result()
            _report(progress, len(rows), spec.runs)
    elif jobs == 1:
        for a, b in batches(spec.runs, 1):
            rows += run_batch(spec, a, b)
            _report(progress, len(rows), spec.runs)
    else:  # forked after the kernels are loaded: every worker starts with them
        with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("fork")) as pool:
            pending = {pool.submit(run_batch, spec, a, b) for a, b in batches(spec.runs, jobs)}
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for future in done:
                    rows += future.result()
                _report(progress, len(rows), spec.runs)
    wall = time.perf_counter() - t0
    return StudyResult(sorted(rows, key=lambda r: r["index"]), wall, compile_s, jobs, dask or "local")


def _report(progress, done: int, total: int) -> None:
    if progress is not None:
        progress(done, total)

