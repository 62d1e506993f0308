"""What a benchmark's ``--json FILE`` writes: its figures and tables, with where they come from.

The Results pages (docs/results/*.md) render these files at build time
(docs/hooks/results_tables.py); CI never reruns a benchmark. Every file holds

- ``command``: the command line that wrote it, as typed from the repository's top;
- ``date``: when it finished (UTC, ISO 8601);
- ``commit``: ``git rev-parse HEAD`` (with ``-dirty`` if tracked files other than
  docs/results/data/ had changes);
- ``machine``: ``cores``, ``python``, ``platform``, the ``loadavg`` at the start and the
  ``load`` over the run (bridge/runs/host_load.py: busy, idle and steal shares of the CPU);
- ``tables``: a list of ``{name, title, columns, rows, null, formats, note}``, what the page shows;

and whatever raw figures the benchmark adds beside them.
"""
from __future__ import annotations

import datetime
import json
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path

from bridge.runs.host_load import cpu_ticks, shares_pct

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "docs" / "results" / "data"


def git_commit() -> str:
    """HEAD's commit, with '-dirty' if tracked files have changes; 'unknown' outside git."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                              check=True).stdout.strip()
        # the results files themselves are outputs: a benchmark rewriting one is no change to the code
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--", ".",
                                f":(exclude){DATA.relative_to(ROOT)}"], cwd=ROOT,
                               capture_output=True, text=True, check=True).stdout.strip()
        return head + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def command_line() -> str:
    """This process's command line as typed from the repository's top: `python benchmarks/x.py ...`."""
    script = Path(sys.argv[0])
    try:
        script = script.resolve().relative_to(ROOT)
    except ValueError:
        pass
    return shlex.join(["python", str(script), *sys.argv[1:]])


class Provenance:
    """Started when the benchmark starts (the load average, the CPU counters), finished by
    ``write`` when it has its figures."""

    def __init__(self, command: str | None = None) -> None:
        self.command = command or command_line()
        self.ticks = cpu_ticks()
        try:
            self.loadavg = [round(x, 2) for x in os.getloadavg()]
        except OSError:
            self.loadavg = None

    def machine(self) -> dict:
        load = shares_pct(self.ticks, cpu_ticks())
        if load is not None:
            load = {k: v for k, v in load.items() if k != "cores"}
        return {"cores": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform(),
                "loadavg": self.loadavg, "load": load}

    def record(self, tables: list[dict], **figures) -> dict:
        date = datetime.datetime.now(datetime.timezone.utc).replace(microsecond=0).isoformat().replace("+00:00", "Z")
        return {"command": self.command, "date": date, "commit": git_commit(), "machine": self.machine(),
                "tables": tables, **figures}

    def write(self, path: str | os.PathLike, tables: list[dict], **figures) -> dict:
        data = self.record(tables, **figures)
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")
        return data


def finite(x):
    """A float for JSON: None for inf and NaN ("never", "no data")."""
    if x is None:
        return None
    x = float(x)
    return x if x == x and abs(x) != float("inf") else None
