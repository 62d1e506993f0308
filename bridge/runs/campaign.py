"""A campaign: one scenario under a matrix of conditions (bridge/runs/conditions.py), each run to
the end and reduced to a row of the table `formation campaign` prints.

Engines: ``swarm`` (the default) runs each condition as a real lockstep swarm (`formation run
--lockstep`, its own run directory under the campaign's); ``reference`` runs it in the
in-process reference simulator, which has the same network model on whole steps (a lockstep
run reproduces it), far faster, for wide sweeps. Process faults (kills, hangs, restarts) and a
lossy MAVLink link need the processes: the reference engine marks those rows "n/a". The
reference engine's conditions run on local cores, or, with ``dask`` (``--dask ADDRESS``), on a Dask
cluster (bridge/runs/cluster.py); the swarm engine stays on this machine.

A row: whether the formation formed, when it settled (position and observer, the worst
follower), the largest formation error after settling, the largest while the faults lasted
(followers no fault touched), failsafes fired, neighbours dropped and re-admitted, estimates
lost, processes left behind, whether every log is complete, and the exit.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, ThreadPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bridge.runs.conditions import Condition
from sim.faults import Fault

ENGINES = ("swarm", "reference")
COLUMNS = ("condition", "formed", "formation_s", "observer_s", "steady_max_m", "fault_max_m", "failsafes",
           "neighbour_changes", "messages_lost", "processes_left", "logs_complete", "wall_s", "exit")
DASK_ENGINE_REFUSAL = ("--dask spreads only --engine reference: the process swarm (--engine swarm) runs on this "
                       "machine, or on the --vehicles hosts of `formation run`")


@dataclass(frozen=True)
class CampaignSpec:
    scenario: str  # a built-in name or a file
    conditions: tuple[Condition, ...]
    engine: str = "swarm"
    out_dir: Path | None = None  # the swarm engine's run directories (default: a temporary one)
    duration_s: float | None = None
    profile: str = "realistic"
    jobs: int = 1
    controller: str | None = None  # every follower runs this MODULE:CLASS (formation run --controller)
    controller_params: tuple[str, ...] = ()  # its KEY=VALUE params (--controller-param)
    dask: str | None = None  # the reference engine's conditions spread over this Dask scheduler (bridge/runs/cluster.py)

    def controller_overrides(self) -> dict:
        """The controller as scenario overrides (bridge/scenario/overrides.py apply_overrides)."""
        if self.controller is None:
            return {}
        return {"controller": self.controller, "controller_param": list(self.controller_params)}

    def controller_argv(self) -> list[str]:
        """The controller as `formation run` options."""
        if self.controller is None:
            return []
        return ["--controller", self.controller, *(a for p in self.controller_params for a in ("--controller-param", p))]


def _worst(values) -> float | None:
    """The largest of per-follower figures (None: one never settled, or has no data)."""
    values = list(values)
    return None if not values or any(v is None for v in values) else max(values)


def fault_window_s(condition: Condition, duration_s: float) -> tuple[float, float] | None:
    """From the first fault or partition to the end of the last: a kill lasts to its restart (or
    to the end of the run), a stop for its duration, a partition from t1 to t2."""
    faults = sorted((Fault.parse(x) for x in condition.overrides.get("fault", [])), key=lambda f: f.t_s)
    spans = []
    for f in faults:
        if f.verb == "stop":
            spans.append((f.t_s, f.t_s + f.for_s))
        elif f.verb == "kill":
            back = [g.t_s for g in faults if g.verb == "restart" and g.target == f.target and g.label == f.label
                    and g.t_s > f.t_s]
            spans.append((f.t_s, min(back) if back else duration_s))
    for text in condition.overrides.get("partition", []):
        t1, t2, _ = text.split(":")
        spans.append((float(t1), float(t2)))
    if not spans:
        return None
    return min(a for a, _ in spans), max(b for _, b in spans)


def touched_labels(condition: Condition) -> set[int]:
    """Followers a fault or a partition acts on directly."""
    out = {Fault.parse(x).label for x in condition.overrides.get("fault", [])}
    for text in condition.overrides.get("partition", []):
        out |= {int(x) for x in text.split(":")[2].split(",")}
    return out


def row_from(condition: Condition, summary: dict, record, wall_s: float, exit_: str, logs_complete: bool) -> dict:
    pos = [v[:3] for v in summary["formation_settling_s"].values()]
    formation_s = _worst(_worst(v) for v in pos)
    observer_s = _worst(_worst(v) for v in summary["observer_settling_s"].values())
    steady = summary.get("steady_max_m", {})
    window = fault_window_s(condition, summary["sim_s"])
    fault_max = None
    if window is not None and record is not None:
        t = record.t_s
        e = np.linalg.norm(record.formation_error_m, axis=2)
        cols = [i for i, l in enumerate(record.labels) if l not in touched_labels(condition)] or list(range(len(record.labels)))
        during = (t >= window[0]) & (t <= window[1])
        if during.any():
            fault_max = float(np.nanmax(e[during][:, cols]))
    return {
        "condition": condition.name, "label": condition.label,
        "formed": formation_s is not None,
        "formation_s": formation_s, "observer_s": observer_s,
        "steady_max_m": _worst(steady.values()) if steady else None,
        "fault_max_m": fault_max,
        "failsafes": sum(v is not None for v in summary.get("failsafe_s", {}).values()),
        "neighbour_changes": sum(summary.get("neighbour_changes", {}).values()),
        "messages_lost": sum(summary.get("messages_lost", {}).values()),
        "processes_left": summary.get("processes_left"),
        "logs_complete": logs_complete, "wall_s": round(wall_s, 2), "exit": exit_,
        "deviation_from_reference_m": summary.get("max_deviation_from_reference_m"),
    }


def run_swarm_condition(spec: CampaignSpec, condition: Condition) -> dict:
    out = spec.out_dir / condition.name
    argv = [sys.executable, "-m", "bridge.cli", "run", spec.scenario, "--lockstep", "--port-base", "0", "--no-gcs",
            "--out", str(out), "--json", "--profile", spec.profile, *spec.controller_argv(), *condition.flags()]
    if spec.duration_s is not None:
        argv += ["--duration", repr(spec.duration_s)]
    t0 = time.monotonic()
    proc = subprocess.run(argv, capture_output=True, text=True)
    wall = time.monotonic() - t0
    try:
        summary = json.loads(proc.stdout)
    except ValueError:
        tail = proc.stderr.strip().splitlines()[-1:] or ["no output"]
        return {"condition": condition.name, "label": condition.label, "formed": False, "exit": f"no report: {tail[0]}",
                "wall_s": round(wall, 2), "logs_complete": False}
    from bridge.runs.run_dir import load_record

    try:
        record = load_record(out)
        complete = all((out / f"agent{k}.csv").exists() for k in record.scenario.labels) and \
            (out / "run.json").exists() and (out / "summary.json").exists()
    except (OSError, ValueError) as exc:
        record, complete = None, False
        summary.setdefault("exit", f"log unreadable: {exc}")
    return row_from(condition, summary, record, wall, summary.get("exit", "completed"), complete)


def run_reference_condition(spec: CampaignSpec, condition: Condition) -> dict:
    """One condition in the reference simulator (in a worker process)."""
    from bridge.runs.report import summarize
    from bridge.scenario.overrides import apply_overrides
    from bridge.scenario.reader import load_scenario
    from sim.engine import simulate

    if condition.has_process_faults:
        return {"condition": condition.name, "label": condition.label, "formed": None,
                "exit": "n/a: process faults need the swarm (--engine swarm)"}
    options = {"profile": spec.profile, **({"duration_s": spec.duration_s} if spec.duration_s else {}),
               **spec.controller_overrides()}
    s = apply_overrides(apply_overrides(load_scenario(spec.scenario), options), condition.overrides)
    t0 = time.monotonic()
    record = simulate(s)  # the compiled loop where it covers the condition, else the general loop
    wall = time.monotonic() - t0
    summary = summarize(record, wall, with_bounds=False)
    return row_from(condition, summary, record, wall, "completed", True)


def run_campaign(spec: CampaignSpec, progress=None) -> list[dict]:
    """Every condition's row, in the matrix's order. progress(done, total, row) after each."""
    if spec.engine not in ENGINES:
        raise ValueError(f"engine must be one of {ENGINES}, got {spec.engine!r}")
    if spec.dask and spec.engine != "reference":
        raise ValueError(DASK_ENGINE_REFUSAL)
    rows: dict[str, dict] = {}

    def finished(c: Condition, fut) -> None:
        try:
            row = fut.result()
        except Exception as exc:  # noqa: BLE001 - one condition's failure is its row, not the campaign's
            row = {"condition": c.name, "label": c.label, "formed": False, "exit": f"error: {exc}"}
        rows[c.name] = row
        if progress is not None:
            progress(len(rows), len(spec.conditions), row)

    if spec.dask:
        from bridge.runs.cluster import run_on_dask

        for i, fut in run_on_dask(spec.dask, run_reference_condition, [(spec, c) for c in spec.conditions]):
            finished(spec.conditions[i], fut)
        return [rows[c.name] for c in spec.conditions]
    work = run_swarm_condition if spec.engine == "swarm" else run_reference_condition
    # A lockstep swarm keeps about two cores busy; the reference simulator one.
    pool_cls = ThreadPoolExecutor if spec.engine == "swarm" else ProcessPoolExecutor
    with pool_cls(max_workers=max(1, spec.jobs)) as pool:
        pending = {pool.submit(work, spec, c): c for c in spec.conditions}
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                finished(pending.pop(fut), fut)
    return [rows[c.name] for c in spec.conditions]


def default_jobs(engine: str) -> int:
    cores = os.cpu_count() or 1
    return max(1, cores // 2) if engine == "swarm" else cores


def _cell(v, fmt: str = "{:.3g}") -> str:
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return "inf" if math.isinf(v) else fmt.format(v)
    return str(v)


def format_table(rows: list[dict]) -> str:
    """The campaign's table (Markdown)."""
    head = ("condition", "formed", "formation s", "observer s", "steady max m", "max while faulted m", "failsafes",
            "nb drops+back", "lost", "left", "logs", "wall s", "exit")
    keys = ("label", "formed", "formation_s", "observer_s", "steady_max_m", "fault_max_m", "failsafes",
            "neighbour_changes", "messages_lost", "processes_left", "logs_complete", "wall_s", "exit")
    lines = ["| " + " | ".join(head) + " |", "| " + " | ".join("---" for _ in head) + " |"]
    for r in rows:
        lines.append("| " + " | ".join(_cell(r.get(k)) for k in keys) + " |")
    return "\n".join(lines)
