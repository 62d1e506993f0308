"""How settling grows with loss and delay: the campaign sweeps, as docs/results/security-and-faults.md shows them.

    python benchmarks/campaign_table.py [--matrix sweep-loss,sweep-burst,sweep-delay] [--engine reference]
                                        [--duration S] [--json FILE]
    python benchmarks/campaign_table.py --matrix default --engine swarm --json FILE

Runs `formation campaign paper --engine ENGINE --matrix M --json` for each matrix M (the reference
simulator by default: the same network model as a lockstep swarm, which reproduces it, in
seconds rather than minutes; deterministic) and prints, per condition, when the observer and
the formation settle, the largest error after settling and the neighbour drops. With
``--engine swarm`` (each condition a real lockstep swarm, about 10 minutes of both cores for the
default matrix) the network conditions and the process faults are two tables, the faults' with
whether it formed, the largest error while the fault lasted and the autopilots' failsafes, and
each row also says how long the run took (``wall s``: the machine's load, recorded beside it). --json FILE
also writes the tables and the campaigns' rows, with the command, date, commit and machine
(benchmarks/results_data.py).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile

from results_data import Provenance

COLUMNS = ["condition", "observer s", "formation s", "max error after, m", "neighbour drops", "estimates lost"]
FORMATS = {"observer s": ".3g", "formation s": ".3g", "max error after, m": ".2g"}


def campaign(matrix: str, engine: str, duration: float | None) -> tuple[str, list[dict]]:
    """`formation campaign paper --engine E --matrix M --json`: the command, and its rows."""
    argv = ["campaign", "paper", "--engine", engine, "--matrix", matrix, "--json"]
    if duration is not None:
        argv += ["--duration", f"{duration:g}"]
    with tempfile.TemporaryDirectory(prefix="campaign-table-") as out:
        run = subprocess.run([sys.executable, "-m", "bridge.cli", *argv, "--out", out], capture_output=True,
                             text=True, check=True)
    return "formation " + " ".join(argv), json.loads(run.stdout)


SWARM_NETWORK_COLUMNS = COLUMNS + ["wall s"]
FAULT_COLUMNS = ["fault", "formed", "observer s", "formation s", "max error while faulted, m", "failsafes",
                 "neighbour drops", "estimates lost", "wall s"]
SWARM_FORMATS = {**FORMATS, "max error while faulted, m": ".3g", "wall s": ".1f"}


def _label(r: dict) -> str:
    return r.get("label", r.get("condition"))


def table(matrix: str, rows: list[dict]) -> dict:
    return {"name": matrix, "title": f"`--matrix {matrix}`", "columns": COLUMNS, "formats": FORMATS, "null": "never",
            "rows": [[_label(r), r.get("observer_s"), r.get("formation_s"),
                      r.get("steady_max_m"), r.get("neighbour_changes"), r.get("messages_lost")]
                     for r in rows]}


def swarm_tables(matrix: str, rows: list[dict]) -> list[dict]:
    """A real-swarm campaign's rows as two tables: the network conditions, and the process faults
    (a row with ``fault_max_m``: the campaign measured a fault's window)."""
    faults = [r for r in rows if r.get("fault_max_m") is not None]
    network = [r for r in rows if r.get("fault_max_m") is None]
    return [
        {"name": f"{matrix}-network", "title": f"`--matrix {matrix} --engine swarm`: the network", "null": "never",
         "columns": SWARM_NETWORK_COLUMNS, "formats": SWARM_FORMATS,
         "rows": [[_label(r), r.get("observer_s"), r.get("formation_s"), r.get("steady_max_m"),
                   r.get("neighbour_changes"), r.get("messages_lost"), r.get("wall_s")] for r in network]},
        {"name": f"{matrix}-faults", "title": f"`--matrix {matrix} --engine swarm`: process faults", "null": "-",
         "columns": FAULT_COLUMNS, "formats": SWARM_FORMATS,
         "rows": [[_label(r), r.get("formed"), r.get("observer_s"), r.get("formation_s"), r.get("fault_max_m"),
                   r.get("failsafes"), r.get("neighbour_changes"), r.get("messages_lost"), r.get("wall_s")]
                  for r in faults]},
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--matrix", default="sweep-loss,sweep-burst,sweep-delay", help="comma-separated matrices")
    ap.add_argument("--engine", default="reference", choices=("reference", "swarm"))
    ap.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's 20 s)")
    ap.add_argument("--json", metavar="FILE", help="also write the tables to FILE (JSON, for docs/results/)")
    args = ap.parse_args()
    prov = Provenance()
    tables, commands, campaigns = [], {}, {}
    for m in args.matrix.split(","):
        commands[m], campaigns[m] = campaign(m, args.engine, args.duration)
        made = swarm_tables(m, campaigns[m]) if args.engine == "swarm" else [table(m, campaigns[m])]
        tables += made
        print(f"\n{commands[m]}")
        for t in made:
            print(" | ".join(t["columns"]))
            for r in t["rows"]:
                print(" | ".join("never" if v is None else f"{v:.3g}" if isinstance(v, float) else str(v) for v in r))
    if args.json:
        prov.write(args.json, tables, runs_by=commands, campaigns=campaigns)


if __name__ == "__main__":
    main()
