"""Tables 5 and 6 of the paper against ours, for both actuator profiles.

    python benchmarks/fidelity_table.py [--json FILE]

Runs `formation simulate paper --json --profile P` for P = ideal and realistic (the reference
simulator, 20 s; deterministic: the figures do not depend on the machine) and prints, per
follower and axis, our settling time under each profile beside the paper's (the values
`formation simulate paper` prints beside ours: bridge/runs/report.py PAPER_TABLE5, PAPER_TABLE6).
--json FILE also writes the tables and both runs' whole JSON, with the command, date, commit
and machine (benchmarks/results_data.py), for docs/results/fidelity.md.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys

from bridge.runs.report import PAPER_TABLE5, PAPER_TABLE6, TABLE5_COLUMNS, TABLE6_COLUMNS
from results_data import Provenance

PROFILES = ("ideal", "realistic")
ERRORS6 = ("e_x (position)", "e_y (position)", "e_z (position)", "e_theta (attitude)", "e_psi (attitude)",
           "e_phi (attitude)")


def simulate(profile: str) -> tuple[str, dict]:
    """`formation simulate paper --json --profile P`: the command, and the JSON it printed."""
    argv = ["simulate", "paper", "--json", "--profile", profile]
    out = subprocess.run([sys.executable, "-m", "bridge.cli", *argv], capture_output=True, text=True, check=True)
    return "formation " + " ".join(argv), json.loads(out.stdout)


def tables(runs: dict[str, dict]) -> list[dict]:
    labels = list(runs[PROFILES[0]]["observer_settling_s"])
    t5 = []
    for key in labels:
        for a in range(3):
            t5.append([int(key), TABLE5_COLUMNS[a],
                       *(runs[p]["observer_settling_s"][key][a] for p in PROFILES),
                       PAPER_TABLE5.get(int(key), (None,) * 3)[a],
                       runs["ideal"].get("bounds", {}).get("observer_s", {}).get(key)])
    t6 = []
    for key in labels:
        for e, name in enumerate(ERRORS6):
            t6.append([int(key), name, *(runs[p]["formation_settling_s"][key][e] for p in PROFILES),
                       PAPER_TABLE6.get(int(key), (None,) * 6)[e]])
    limits = []
    for p in PROFILES:
        r = runs[p]
        limits.append([p, max(r["final_position_error_m"].values()), max(r["max_thrust_n"].values()),
                       r["limits"]["thrust_max_n"], max(r["max_tilt_rad"].values()), r["limits"]["tilt_max_rad"]])
    fmt = {c: ".3f" for c in ("ours, ideal", "ours, realistic", "paper", "bound (15)")}
    return [
        {"name": "table5", "title": "Table 5: observer settling time, s (worst axis error inside 0.01 m from then on)",
         "columns": ["follower", "estimate error", "ours, ideal", "ours, realistic", "paper", "bound (15)"],
         "rows": t5, "formats": fmt, "null": "never"},
        {"name": "table6", "title": "Table 6: formation settling time, s (inside 0.01 m / 0.01 rad from then on)",
         "columns": ["follower", "error", "ours, ideal", "ours, realistic", "paper"],
         "rows": t6, "formats": fmt, "null": "never"},
        {"name": "limits", "title": "At the limits (worst follower; limits: the laws' own, for the mass they assume)",
         "columns": ["profile", "final position error, m", "max thrust, N", "thrust limit, N", "max tilt, rad",
                     "tilt limit, rad"],
         "rows": limits, "null": "none",
         "formats": {"final position error, m": ".2e", "max thrust, N": ".2f", "thrust limit, N": ".2f",
                     "max tilt, rad": ".3f", "tilt limit, rad": ".3f"}},
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", metavar="FILE", help="also write the tables to FILE (JSON, for docs/results/)")
    args = ap.parse_args()
    prov = Provenance()
    commands, runs = {}, {}
    for p in PROFILES:
        commands[p], runs[p] = simulate(p)
    out = tables(runs)
    for t in out:
        print(f"\n{t['title']}")
        print(" | ".join(t["columns"]))
        for r in t["rows"]:
            print(" | ".join("never" if v is None else f"{v:.3f}" if isinstance(v, float) else str(v) for v in r))
    if args.json:
        prov.write(args.json, out, runs_by=commands, runs=runs,
                   paper={"table5": {str(k): v for k, v in PAPER_TABLE5.items()},
                          "table6": {str(k): v for k, v in PAPER_TABLE6.items()},
                          "table5_columns": TABLE5_COLUMNS, "table6_columns": TABLE6_COLUMNS})


if __name__ == "__main__":
    main()
