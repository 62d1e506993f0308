"""A run directory: what `formation run` writes and `formation report` reads.

    <dir>/run.json            scenario name or path, overrides, mode, labels, ports, exit status
    <dir>/agent<k>.csv        each agent's time series (bridge/runs/series.py, CSV_COLUMNS)
    <dir>/vehicle<k>.tlog     each autopilot's MAVLink log (mavlogdump.py reads it)
    <dir>/vehicle<k>.log      each autopilot's state log; <dir>/<process>.stderr each process's log
    <dir>/agent<k>_timing.csv each agent's step clock (step, sim t, wall t, neighbour message age)
    <dir>/agent<k>_trust.csv  every drop and re-admission of a neighbour (sim t, neighbour, trusted, reason)
    <dir>/agent<k>_inputs.json each agent process's input counters (received, dropped by reason, lost)
    <dir>/faults.json         the scheduled faults as carried out (sim t, what was done, wall time, pid)
    <dir>/vehicle<k>_truth.csv each autopilot's true and reported state, by stamp (bridge/runs/series.py)
    <dir>/summary.json        the report as JSON (the keys of `formation simulate --json`)

``load_record`` turns the agents' series back into the RunRecord the reference simulator
produces, on the nominal outer-step grid (real-time series are interpolated onto it), so
the same report and plots apply. The vehicles' states are their autopilots' truth where a
truth series exists (joined to the agents' steps by stamp); what the agents read (with sensor
noise, not the truth) is the record's measured state.
the same report and plots apply. A swarm that spans hosts (``formation run --vehicles``) leaves
one run directory per host, each with its own vehicles: ``load_record(dir_a, dir_b, ...)``
merges them, refusing directories of different runs (scenario, overrides or mode) and labels
that two directories both hold or that none holds.
"""
from __future__ import annotations

import json
import logging
import re
from collections import Counter
from pathlib import Path

import numpy as np

from bridge.scenario.overrides import apply_overrides
from bridge.scenario.reader import load_scenario
from bridge.runs.series import CSV_COLUMNS, EmptySeries, read_series, read_truth
from sim.reference import RunRecord
from sim.scenario import Scenario

log = logging.getLogger(__name__)


def scenario_of(run_dir: Path) -> tuple[Scenario, dict]:
    meta = json.loads((run_dir / "run.json").read_text())
    s = apply_overrides(load_scenario(meta["scenario"]), meta.get("overrides", {}))
    return s, meta


_FAILSAFE = re.compile(r"^t=\s*(?P<t>[-0-9.]+) .*failsafe: no offboard setpoint")


def first_failsafe_s(log_path: Path) -> float | None:
    """The sim time of a vehicle's first offboard-loss failsafe, from its state log."""
    if not log_path.exists():
        return None
    for line in log_path.read_text().splitlines():
        m = _FAILSAFE.match(line)
        if m:
            return float(m.group("t"))
    return None


def merge_counters(runs: list[dict]) -> dict:
    """The input counters of every process an agent label had (a replacement adds one), summed
    (the clock offset is the first process's)."""
    total: dict = {}
    for run in runs:
        for key, value in run.items():
            if key == "autopilot_clock_offset_s":
                total.setdefault(key, value)
                continue
            if isinstance(value, dict):
                c = Counter(total.get(key, {}))
                c.update({str(k): v for k, v in value.items()})
                total[key] = dict(c)
            else:
                total[key] = total.get(key, 0) + value
    return total


def fault_summary(run_dirs: list[Path], s: Scenario, meta: dict) -> dict:
    """The keys of a degraded run: per label, the first offboard-loss failsafe of the run (sim s,
    or None), the neighbour drops plus re-admissions, the estimates that did not arrive (lost on
    the emulated network, as its receivers counted them); the children alive after the run,
    the children that failed, and the faults as carried out."""
    labels = [str(l) for l in s.labels]
    changes, lost, failsafe = {}, {}, {}

    def where(name: str) -> Path:  # several hosts' directories (formation run --vehicles): whichever has it
        return next((d / name for d in run_dirs if (d / name).exists()), run_dirs[0] / name)

    for l in labels:
        trust = where(f"agent{l}_trust.csv")
        changes[l] = max(len(trust.read_text().splitlines()) - 1, 0) if trust.exists() else 0
        inputs = where(f"agent{l}_inputs.json")
        counters = merge_counters(json.loads(inputs.read_text())) if inputs.exists() else {}
        lost[l] = int(sum(counters.get("emulated_lost", {}).values()))
        t = first_failsafe_s(where(f"vehicle{l}.log"))  # the autopilot's clock: to the swarm's
        t = None if t is None else round(t + counters.get("autopilot_clock_offset_s", 0.0), 6)
        # Only the run's: the autopilots outlive the agents by the launcher's stop, which in
        # real time can take over COM_OF_LOSS_T on a loaded machine.
        failsafe[l] = t if t is not None and t <= s.duration_s + 1e-6 else None
    faults = [f for d in run_dirs if (d / "faults.json").exists() for f in json.loads((d / "faults.json").read_text())]
    left = [json.loads((d / "run.json").read_text()).get("processes_left") for d in run_dirs[1:]] + \
        [meta.get("processes_left")]
    return {
        "failsafe_s": failsafe,
        "neighbour_changes": changes,
        "messages_lost": lost,
        "processes_left": None if None in left else sum(left),
        "failures": [f for d in run_dirs for f in json.loads((d / "run.json").read_text()).get("failures", [])],
        "faults": faults,
    }


def step_timings(*run_dirs: str | Path) -> list[np.ndarray]:
    """Every agent's step clock (agent<k>_timing.csv: step, t_s, wall_s, neighbour_age_s), one
    structured array per file, in file-name order."""
    return [np.atleast_1d(np.genfromtxt(f, delimiter=",", names=True))
            for f in sorted(f for d in run_dirs for f in Path(d).glob("agent*_timing.csv"))]


def series_paths(run_dirs: list[Path], scenario: Scenario) -> dict[int, Path]:
    """Where each label's series is among several run directories of one run (module docstring)."""
    where: dict[int, Path] = {}
    for d in run_dirs:
        for label in scenario.labels:
            path = d / f"agent{label}.csv"
            if path.exists():
                if label in where:
                    raise ValueError(f"agent {label} is in two run directories: {where[label].parent} and {d}")
                where[label] = path
    missing = [f.label for f in scenario.followers if f.label not in where]
    if missing:
        raise ValueError(f"no series of agent(s) {missing} in {', '.join(map(str, run_dirs))}")
    return where


def record_end_s(series_ends_s: list[float], dt_s: float, real_time: bool) -> float:
    """The time the record of a run ends (to half a period past its last step).

    Lockstep: where the longest series ends; every agent that lives steps to the same last
    step, so a shorter series is one whose agent died (even a step before the others stopped:
    they wait for it), and it is NaN after its end.

    Real time: the last step that every follower that flew to the end reached. Each agent steps
    on its own vehicle's state, at its own instants, and stops at the first state past the run's
    duration: an agent whose last push or two came late (drained together, the newest past the
    end) ends a step or two short of the others. Ending the record at the longest series would
    leave such a follower NaN at the end: reported as never settling, with no final error, though
    it flew to the end. A series ending more than two periods before the longest one died (a
    fault) and does not shorten the record."""
    longest = max(series_ends_s)
    if not real_time:
        return longest + 0.5 * dt_s
    ran_to_end = [t for t in series_ends_s if t >= longest - 2.5 * dt_s]
    return min(ran_to_end) + 0.5 * dt_s


def _series_or_empty(path: Path) -> dict[str, np.ndarray]:
    """A follower's series; one whose agent logged no step (it died engaging, say) becomes a
    single row of NaN at t = 0, so that the rest of the swarm is still reported (the launcher
    names the failure)."""
    try:
        return read_series(path)
    except EmptySeries:
        log.warning("%s: no step logged; that follower is reported as NaN", path)
        out = {c: np.array([np.nan]) for c in CSV_COLUMNS}
        out["t_s"], out["step"], out["stamp_ms"] = np.array([0.0]), np.array([0.0]), np.array([-1.0])
        return out


def load_record(run_dir: str | Path, *more_dirs: str | Path) -> RunRecord:
    dirs = [Path(run_dir), *map(Path, more_dirs)]
    s, meta = scenario_of(dirs[0])
    for d in dirs[1:]:
        other = json.loads((d / "run.json").read_text())
        for key in ("scenario", "overrides", "mode"):
            if other.get(key) != meta.get(key):
                raise ValueError(f"{d} is not part of the run in {dirs[0]}: {key} {other.get(key)!r} != {meta.get(key)!r}")
    paths = series_paths(dirs, s)
    labels = [f.label for f in s.followers]
    series = {l: _series_or_empty(paths[l]) for l in labels}
    leader = read_series(paths[0]) if 0 in paths else None
    dt = 1.0 / s.outer_rate_hz
    # A series that ends early (its agent died and was not restarted) is NaN after its end, not held.
    t_end = record_end_s([float(sr["t_s"][-1]) for sr in series.values()], dt, meta.get("mode") == "realtime")
    grid = np.arange(int(np.floor(t_end / dt + 1e-9)) + 1) * dt

    def on_grid(t, values):
        out = np.stack([np.interp(grid, t, values[:, c]) for c in range(values.shape[1])], axis=-1)
        out[grid > t[-1] + 0.5 * dt] = np.nan  # a series that ends early (its agent died) is not held
        return out

    def columns(sr, cols):
        return np.stack([sr[c] for c in cols], axis=-1)

    def states(label, sr):
        """(truth, measured): each (rows, 9) p, v, att at the agent's rows."""
        measured = columns(sr, ["p_x", "p_y", "p_z", "v_x", "v_y", "v_z", "theta", "psi", "phi"])
        path = paths[label].parent / f"vehicle{label}_truth.csv"  # the vehicle's host's directory
        try:
            tr = read_truth(path)
        except (FileNotFoundError, EmptySeries):  # no truth log, or its vehicle never stepped
            return measured, measured
        cols = ["p_x", "p_y", "p_z", "v_x", "v_y", "v_z", "theta", "psi", "phi"]
        truth = np.stack([np.interp(sr["stamp_ms"], tr["stamp_ms"], tr[c]) for c in cols], axis=-1)
        return truth, measured

    per = {l: states(l, series[l]) for l in labels}
    truth = np.stack([on_grid(series[l]["t_s"], per[l][0]) for l in labels], axis=1)  # (K, N, 9)
    meas = np.stack([on_grid(series[l]["t_s"], per[l][1]) for l in labels], axis=1)

    def stack(cols):
        return np.stack([on_grid(series[l]["t_s"], columns(series[l], cols)) for l in labels], axis=1)

    if s.leader_kind == "virtual" or leader is None:
        lp = np.array([s.trajectory.state(t)[0] for t in grid])
        lv = np.array([s.trajectory.state(t)[1] for t in grid])
    else:
        lx = on_grid(leader["t_s"], states(0, leader)[0])
        lp, lv = lx[:, 0:3], lx[:, 3:6]
    # Angles are interpolated unwrapped, then the record wraps errors as the simulator does.
    # What the agents read (the autopilots' reports, float32 on the wire) is kept even without noise.
    rec = RunRecord(s, grid, tuple(labels), lp, lv, truth[..., 0:3], truth[..., 3:6], truth[..., 6:9],
                    stack(["theta_d", "psi_d", "phi_d"]), stack(["thrust_n"])[..., 0],
                    stack(["saturated"])[..., 0] > 0.5, stack(["p_est_x", "p_est_y", "p_est_z"]),
                    stack(["v_est_x", "v_est_y", "v_est_z"]), wall_s=float(meta.get("wall_s", 0.0)),
                    p_meas_m=meas[..., 0:3], v_meas_mps=meas[..., 3:6], att_meas_rad=meas[..., 6:9])
    rec.extra["mode"] = meta.get("mode")
    return rec
