"""`formation report DIR`: render a run directory again (tables, JSON, plots)."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from bridge.cmd_run import build_summary, print_summary


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("run_dir", help="a directory written by `formation run`")
    p.add_argument("--plot", action="store_true", help="write the figures into the run directory")
    p.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    run_dir = Path(args.run_dir)
    if not (run_dir / "run.json").exists():
        print(f"formation report: {run_dir} is not a run directory (no run.json)", file=sys.stderr)
        return 2
    try:
        record, summary = build_summary(run_dir)
    except (OSError, ValueError, KeyError) as exc:
        print(f"formation report: {run_dir}: {exc}", file=sys.stderr)
        return 1
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    if args.plot:
        from bridge.plots import write_plots
        summary["plots"] = [str(p) for p in write_plots(record, run_dir)]
    print_summary(summary, args.json)
    return 0
