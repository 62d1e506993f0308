"""docs/reference/run-directory.md against what a real run writes.

One short lockstep run of the paper's scenario, with a kill and a restart (faults.json, a
replacement's files), --plot and --signing, and one `formation simulate --json`. Then: every
file in the run directory matches a file the page names, and every file the page says such a
run writes is there; every JSON key of run.json, summary.json, `--json` (run and simulate),
faults.json and agent<k>_inputs.json is in the page, and every key the page says such a run has
is there; every CSV column is in the page and every documented column is in the file.

Keys are dotted paths; a dict keyed by labels ("1", "2", ...) is `<k>`, a list of objects `[]`;
a dict the page documents as one key (``overrides``, a counter by reason) is not gone into.
"""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from processes import alive

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "reference" / "run-directory.md"
DURATION_S = "1"
FAULTS = ["t=0.4 kill agent 2", "t=0.6 restart agent 2"]
# What the run below does, in the page's "When" words
RUN_HAS = {"every run", "always", "`formation run`", "`--fault`", "a restart", "`--plot`", "`--signing`"}
SIMULATE_HAS = {"always", "`formation simulate`"}
SIMULATE_MAY_HAVE = {"always", "`--plot`", "`formation simulate`"}  # a key of `simulate --json` documented as run-only is an error


def tables() -> dict[str, list[list[str]]]:
    """The page's tables by section heading: rows of cells (header and rule left out)."""
    out: dict[str, list[list[str]]] = {}
    section = ""
    for line in PAGE.read_text().splitlines():
        if line.startswith("## "):
            section = line[3:].strip()
            out[section] = []
        elif line.startswith("|"):
            cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip().strip("|"))]
            if cells[0] not in ("Key", "File") and not set(cells[0]) <= set("-"):
                out[section].append(cells)
    return out


def code(cell: str) -> str:
    m = re.fullmatch(r"`([^`]+)`", cell)
    assert m, f"a key or file cell must be one `code` span: {cell!r}"
    return m.group(1)


def keys_of(section: str) -> dict[str, str]:
    """A key table: key -> its When."""
    rows = tables()[section]
    assert rows, f"no table under '## {section}' in {PAGE.name}"
    return {code(r[0]): r[2] for r in rows}


def flatten(obj, documented: set[str], prefix: str = "") -> set[str]:
    if isinstance(obj, list):
        items = [x for x in obj if isinstance(x, (dict, list))]
        if not items:
            return {prefix}
        inner = set().union(*(flatten(x, documented, prefix + "[]") for x in items))
        return inner | ({prefix} if prefix else set())  # the list itself is a key too
    if isinstance(obj, dict):
        opaque = prefix in documented and not any(d.startswith(prefix + ".") for d in documented)
        if not obj or opaque:
            return {prefix}
        out = set()
        for key, value in obj.items():
            name = "<k>" if key.isdigit() else key
            out |= flatten(value, documented, f"{prefix}.{name}" if prefix else name)
        return out
    return {prefix}


def check_keys(what: str, obj, section: str, has: set[str], may_have: set[str] | None = None) -> None:
    documented = keys_of(section)
    found = flatten(obj, set(documented))
    undocumented = sorted(k for k in found if k not in documented)
    assert not undocumented, f"{what}: keys missing from '## {section}' of {PAGE.name}: {undocumented}"
    if may_have is not None:
        wrong = sorted(k for k in found if documented[k] not in may_have)
        assert not wrong, f"{what} has keys the page says it cannot have: {wrong}"
    absent = sorted(k for k, when in documented.items() if when in has and k not in found)
    assert not absent, f"{what}: keys '## {section}' of {PAGE.name} documents that are not there: {absent}"


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("docs_run") / "run"
    argv = [sys.executable, "-m", "bridge.cli", "run", "paper", "--lockstep", "--duration", DURATION_S,
            "--out", str(out), "--json", "--plot", "--signing", "--port-base", "0"]
    for f in FAULTS:
        argv += ["--fault", f]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    meta = json.loads((out / "run.json").read_text())
    assert not [p for p in meta["pids"] + [meta["fork_server_pid"]] if alive(p)], "processes left behind"
    return out, json.loads(proc.stdout)


@pytest.fixture(scope="module")
def simulated():
    proc = subprocess.run([sys.executable, "-m", "bridge.cli", "simulate", "paper", "--duration", DURATION_S, "--json"],
                          capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return json.loads(proc.stdout)


def pattern(name: str) -> re.Pattern:
    return re.compile(re.escape(name).replace(re.escape("<k>"), r"\d+").replace(re.escape("<n>"), r"\d+"))


def test_every_file_is_documented_and_every_documented_file_is_written(run):
    out, _ = run
    rows = tables()["Files"]
    documented = {code(r[0]): r[1] for r in rows}
    files = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    undocumented = [f for f in files if not any(pattern(d).fullmatch(f) for d in documented)]
    assert not undocumented, f"files of a run missing from {PAGE.name}: {undocumented}"
    absent = [d for d, when in documented.items() if when in RUN_HAS
              and not any(pattern(d).fullmatch(f) for f in files)]
    assert not absent, f"files {PAGE.name} says this run writes that are not there: {absent}"


def test_run_json(run):
    out, _ = run
    check_keys("run.json", json.loads((out / "run.json").read_text()), "`run.json`", RUN_HAS)


def test_summary_json_and_run_json_output(run):
    out, printed = run
    summary = json.loads((out / "summary.json").read_text())
    check_keys("summary.json", summary, "`summary.json` and `--json`", RUN_HAS - {"`--plot`"})
    check_keys("formation run --json", printed, "`summary.json` and `--json`", RUN_HAS)
    assert {k: v for k, v in printed.items() if k != "plots"} == summary, "--json is summary.json and plots"


def test_simulate_json_output(simulated):
    check_keys("formation simulate --json", simulated, "`summary.json` and `--json`", SIMULATE_HAS, SIMULATE_MAY_HAVE)


def test_faults_json(run):
    out, _ = run
    check_keys("faults.json", json.loads((out / "faults.json").read_text()), "`faults.json`",
               RUN_HAS - {"a restart"})


def test_inputs_json(run):
    out, _ = run
    paths = sorted(out.glob("agent*_inputs.json"))
    assert len(paths) == 4
    for path in paths:
        check_keys(path.name, json.loads(path.read_text()), "`agent<k>_inputs.json`", RUN_HAS)


def test_csv_columns(run):
    out, _ = run
    documented: dict[str, list[str]] = {}
    for r in tables()["CSV columns"]:
        documented.setdefault(code(r[0]), []).extend(re.findall(r"`([^`]+)`", r[1]))
    assert len(documented) == 4
    for name, columns in documented.items():
        paths = [p for p in out.iterdir() if pattern(name).fullmatch(p.name)]
        assert paths, f"no {name} in the run"
        for path in paths:
            header = path.read_text().splitlines()[0].split(",")
            assert header == columns, f"{path.name}: the header is {header}, {PAGE.name} says {columns}"
