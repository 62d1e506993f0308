"""`formation campaign SCENARIO`: the scenario under a matrix of conditions, a table of how it
fared under each (bridge/runs/campaign.py), written to DIR/campaign.json, campaign.md and a figure
of the formation error against loss rate and delay."""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import tomllib
from pathlib import Path

from bridge.runs.cluster import ClusterError
from bridge.runs.campaign import DASK_ENGINE_REFUSAL, ENGINES, CampaignSpec, default_jobs, format_table, run_campaign
from bridge.runs.conditions import FAULT_MATRIX, ROBUSTNESS_TABLE, SWEEPS, Condition
from bridge.cli.options import add_controller_arguments, controller_options

BUILTIN = {"default": FAULT_MATRIX, "robustness": ROBUSTNESS_TABLE,
           **{f"sweep-{k.replace(', ', '-').replace(' ', '-')}": v for k, v in SWEEPS.items()}}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="built-in name (e.g. paper) or a TOML file")
    p.add_argument("--matrix", default="default",
                   help=f"the conditions: {', '.join(BUILTIN)}, or a TOML file of [[conditions]] (name, label, "
                        "options = {net = '...', fault = ['...'], wind = ..., ...}); default: network and faults")
    p.add_argument("--engine", choices=ENGINES, default="swarm",
                   help="swarm: each condition a real lockstep swarm (default); reference: the reference simulator "
                        "(same network model, far faster; no process faults)")
    p.add_argument("--jobs", type=int, default=None, help="conditions run at once (default: what the machine allows)")
    p.add_argument("--dask", metavar="ADDRESS",
                   help="--engine reference only: run the conditions on the Dask cluster whose scheduler is at ADDRESS "
                        "(needs the cluster extra: pip install 'formation-sitl[cluster]')")
    p.add_argument("--duration", type=float, metavar="S", help="simulated seconds (default: the scenario's)")
    p.add_argument("--profile", default="realistic", help="actuator profile (default realistic)")
    p.add_argument("--out", metavar="DIR", help="where the table, the figure and the runs go (default: a temporary dir)")
    p.add_argument("--json", action="store_true", help="print the rows as JSON instead of the table")
    add_controller_arguments(p)


def load_matrix(name: str) -> tuple[Condition, ...]:
    if name in BUILTIN:
        return BUILTIN[name]
    path = Path(name)
    if not path.exists():
        raise ValueError(f"no matrix {name!r}: not a file, and not one of {', '.join(BUILTIN)}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ValueError(f"{name}: not valid TOML: {exc}") from None
    items = data.get("conditions")
    if not isinstance(items, list) or not items:
        raise ValueError(f"{name}: needs a non-empty array of [[conditions]]")
    out = []
    for i, item in enumerate(items):
        if not isinstance(item, dict) or not isinstance(item.get("name"), str):
            raise ValueError(f"{name}: conditions[{i}].name must be a string")
        unknown = sorted(set(item) - {"name", "label", "options"})
        if unknown:
            raise ValueError(f"{name}: conditions[{i}]: unknown key(s) {unknown}")
        options = {k.replace("-", "_"): v for k, v in item.get("options", {}).items()}
        options = {("wind_mps" if k == "wind" else k): v for k, v in options.items()}
        try:
            out.append(Condition(item["name"], str(item.get("label", item["name"])), options))
        except ValueError as exc:
            raise ValueError(f"{name}: conditions[{i}]: {exc}") from None
    return tuple(out)


def _checked_controller(args: argparse.Namespace) -> dict:
    """The --controller overrides, loaded once against the scenario (the class imports, its
    params parse); raises ValueError naming what is wrong."""
    options = controller_options(args)
    if options or args.controller_param:
        from sim.scenario import ScenarioError
        from bridge.scenario.overrides import apply_overrides
        from bridge.scenario.reader import load_scenario

        try:
            apply_overrides(load_scenario(args.scenario), {"controller_param": [], **options})
        except (ScenarioError, OSError) as exc:
            raise ValueError(str(exc)) from None
    return options


def run(args: argparse.Namespace) -> int:
    try:
        conditions = load_matrix(args.matrix)
    except ValueError as exc:
        print(f"formation campaign: {exc}", file=sys.stderr)
        return 2
    try:
        controller = _checked_controller(args)
    except ValueError as exc:  # before any condition runs: one bad controller, not a table of failed rows
        print(f"formation campaign: {exc}", file=sys.stderr)
        return 2
    if args.dask and args.engine != "reference":
        print(f"formation campaign: {DASK_ENGINE_REFUSAL}", file=sys.stderr)
        return 2
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="campaign-"))
    out.mkdir(parents=True, exist_ok=True)
    spec = CampaignSpec(args.scenario, conditions, args.engine, out, args.duration, args.profile,
                        args.jobs or default_jobs(args.engine), controller.get("controller"),
                        tuple(controller.get("controller_param", ())), args.dask)
    err = sys.stderr
    tty = err.isatty()

    def progress(done: int, total: int, row: dict) -> None:
        bar = "#" * (25 * done // total)
        text = f"  campaign [{bar:<25}] {done}/{total}  {row['condition']}: {'formed' if row.get('formed') else row.get('exit')}"
        err.write(("\r" + text.ljust(100)) if tty else text + "\n")
        err.flush()

    print(f"campaign: {len(conditions)} conditions on {args.scenario}"
          + (f" with controller {spec.controller}" if spec.controller else "")
          + f", engine {args.engine}, " + (f"on the Dask cluster at {args.dask}" if args.dask else f"{spec.jobs} at a time")
          + f", in {out}", file=err)
    try:
        rows = run_campaign(spec, progress)
    except ClusterError as exc:
        print(f"formation campaign: {exc}", file=sys.stderr)
        return 2
    if tty:
        err.write("\n")
    table = format_table(rows)
    (out / "campaign.json").write_text(json.dumps(rows, indent=2))
    (out / "campaign.md").write_text(table + "\n")
    try:
        from bridge.runs.plots import write_campaign_plot
        figure = write_campaign_plot(rows, conditions, out / "campaign.png")
    except ImportError:
        figure = None
    if args.json:
        print(json.dumps(rows, indent=2))
    else:
        print(table)
        print(f"\n  {out / 'campaign.json'}, {out / 'campaign.md'}" + (f", {figure}" if figure else ""))
    # A condition under which the formation does not form is a finding, not an error; a condition
    # that could not be run is.
    return 1 if any(str(r.get("exit", "")).startswith(("error", "no report")) for r in rows) else 0
