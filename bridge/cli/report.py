"""`formation report DIR...`: render a run directory again (tables, JSON, plots); several
directories of one swarm that spanned hosts (`formation run --vehicles`) are merged into one
report, written (summary.json, plots) into the first."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from bridge.cli.run import build_summary, print_summary
from bridge.runs.json_file import write_json


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", nargs="+", help="a directory written by `formation run`, or one per host of a run")
    p.add_argument("--plot", action="store_true", help="write the figures into the run directory")
    p.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    dirs = [Path(d) for d in args.run_dir]
    for d in dirs:
        if not (d / "run.json").exists():
            print(f"formation report: {d} is not a run directory (no run.json)", file=sys.stderr)
            return 2
    run_dir = dirs[0]
    try:
        record, summary = build_summary(run_dir, more_dirs=tuple(dirs[1:]))
    except (OSError, ValueError, KeyError) as exc:
        print(f"formation report: {' '.join(map(str, dirs))}: {exc}", file=sys.stderr)
        return 1
    write_json(run_dir / "summary.json", summary)
    if args.plot:
        from bridge.runs.plots import write_plots
        summary["plots"] = [str(p) for p in write_plots(record, run_dir)]
    print_summary(summary, args.json)
    return 0
