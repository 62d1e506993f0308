"""docs/reference/scenario-file.md against the scenario reader (bridge/scenario/reader.py).

The keys the reader accepts are found by reading a document that holds every table (and one of
each array) with ``Table``'s reads recorded: every key it looks for, at every table path, with
how it is read (number, string, ...), its choices and its sign check. The [controller] table is
not read through ``Table``: its keys are the sets ``parse_controller_table`` subtracts from the
table's (found in its source). Then:

- every key the reader looks for is in the page, and every key in the page is one it looks for;
- every default the page states as a value is what the reader takes: the document without the
  key and with the key set to the stated value give the same Scenario; a *required* key left out
  is refused;
- a `> 0` or `≥ 0` check is what the reader checks (0 or -1 refused), and a number the reader
  checks positive (non-negative) is marked `> 0` (`≥ 0`); a `one of` list is the reader's choices;
- the type column says what the reader reads (number, string, bool, 3 numbers), and the unit
  column the unit the key's name ends with.
"""
from __future__ import annotations

import ast
import copy
import dataclasses
import inspect
import re
import tomllib
from pathlib import Path

import numpy as np
import pytest

from bridge.scenario import controller_loader
from bridge.scenario.reader import parse_scenario
from bridge.scenario.table import Table
from sim.scenario import ScenarioError

ROOT = Path(__file__).resolve().parents[2]
PAGE = ROOT / "docs" / "reference" / "scenario-file.md"
CONTROLLER = "examples/linear_consensus.py:LinearConsensus"

# Every table, and one item of each array, with only the keys the reader requires.
BASE = {
    "name": "t", "duration_s": 1.0,
    "time": {}, "origin": {}, "vehicle": {}, "plant": {}, "disturbance": {"sensor": {}},
    "leader": {"trajectory": {"radius_m": 5.0, "rate_radps": 0.2}, "vehicle": {}, "plant": {}, "sensor": {}},
    "followers": [{"label": 1, "offset_m": [0.0, 0.0, 10.0], "position_m": [0.8, 0.0, -5.0],
                   "vehicle": {}, "plant": {}, "sensor": {}}],
    "graph": {"edges": [[0, 1]]},
    "observer": {}, "position_control": {}, "attitude_control": {}, "differentiator": {},
    "actuators": {"realistic": {}}, "metrics": {},
    "network": {"edges": [{"from": 0, "to": 1}], "partitions": [{"t_start_s": 0.2, "t_end_s": 0.4, "labels": [1]}]},
    "link_network": {}, "agent": {},
    "faults": [{"t_s": 0.5, "verb": "kill", "target": "agent", "label": 1}],
    "controller": {"class": CONTROLLER, "vehicles": [{"label": 1, "class": CONTROLLER}]},
}
# The same with a [mission] (one item of each command, a waypoint first: the one that reads the
# keys with defaults), its leader placed by position_m instead of a trajectory.
MISSION_BASE = {**BASE, "leader": {"kind": "vehicle", "position_m": [0.0, 0.0, 0.0], "vehicle": {}, "plant": {},
                                   "sensor": {}},
                "mission": {"items": [{"command": "waypoint", "position_m": [1.0, 0.0, 1.0]},
                                      {"command": "takeoff", "z_m": 2.0, "yaw_deg": 0.0},
                                      {"command": "loiter_time", "z_m": 2.0, "time_s": 1.0},
                                      {"command": "change_speed", "speed_mps": 2.0},
                                      {"command": "land", "position_m": [0.0, 0.0]}, {"command": "return"}]}}
ARRAYS = {"followers", "faults", "network.edges", "network.partitions", "controller.vehicles", "mission.items"}
# The unit a key's name ends with -> what the unit column must hold
SUFFIX_UNITS = {"_per_sqrt_s": "", "_hz": "Hz", "_deg": "deg", "_kg": "kg", "_kgm2": "kg·m²", "_mps2": "m/s²", "_radps": "rad/s",
                "_mps": "m/s", "_ms": "ms", "_rad": "rad", "_m": "m", "_s": "s"}


def norm(path: str) -> str:
    """followers[0].vehicle, followers[k].vehicle -> followers[].vehicle"""
    return re.sub(r"\[(\d+|k)\]", "[]", path)


@dataclasses.dataclass
class Read:
    how: set = dataclasses.field(default_factory=set)  # number, string, boolean, vector
    choices: set | None = None
    positive: bool = False
    nonnegative: bool = False


def parse(doc: dict):
    return parse_scenario(copy.deepcopy(doc), ROOT)


def base_for(path: str) -> dict:
    """The document a table path's keys are tried in: MISSION_BASE for [mission]'s, else BASE."""
    return MISSION_BASE if path.startswith("mission") else BASE


def reader_keys() -> dict[tuple[str, str], Read]:
    """(table path, key) -> how the reader reads it, from a read of BASE with Table's reads recorded."""
    reads: dict[tuple[str, str], Read] = {}

    def entry(table, key):
        return reads.setdefault((norm(table.path), key), Read())

    def wrap(name):
        original = getattr(Table, name)

        def recorded(self, key, *args, **kwargs):
            e = entry(self, key)
            if name == "number":
                e.how.add("number")
                e.positive |= kwargs.get("positive", False)
                e.nonnegative |= kwargs.get("nonnegative", False) or kwargs.get("positive", False)
            elif name == "string":
                e.how.add("string")
                choices = kwargs.get("choices", args[1] if len(args) > 1 else None)
                if choices is not None:
                    e.choices = set(choices)
            elif name in ("boolean", "vector"):
                e.how.add(name)
            return original(self, key, *args, **kwargs)
        return original, recorded

    mp = pytest.MonkeyPatch()
    try:
        for name in ("raw", "has", "number", "string", "boolean", "vector"):
            original, recorded = wrap(name)
            mp.setattr(Table, name, recorded)
        parse(BASE)
        parse(MISSION_BASE)
    finally:
        mp.undo()
    # [controller]: the key sets parse_controller_table subtracts (the table's, then a vehicle's)
    tree = ast.parse(inspect.getsource(controller_loader.parse_controller_table))
    sets = [{e.value for e in node.elts} for node in ast.walk(tree) if isinstance(node, ast.Set)]
    assert len(sets) == 2, "parse_controller_table's key sets changed: update this test"
    for path, keys in zip(("controller", "controller.vehicles[]"), sets):
        for key in keys:
            reads.setdefault((path, key), Read())
    return reads


@dataclasses.dataclass
class Row:
    path: str
    key: str
    type: str
    unit: str
    default: str
    check: str
    meaning: str


def page_rows() -> tuple[list[Row], set[str]]:
    """The page's key rows (one per table path its section names) and its sections' paths."""
    rows, sections, paths = [], set(), []
    for line in PAGE.read_text().splitlines():
        if line.startswith("## "):
            paths = [norm(p.strip("[]") if p.startswith("[") else p) for p in re.findall(r"`([^`]+)`", line)] or [""]
            sections.update(paths)
            continue
        cells = [c.strip() for c in re.split(r"(?<!\\)\|", line.strip().strip("|"))] if line.startswith("|") else []
        if len(cells) != 5 or cells[0] == "Key" or set(cells[0]) <= set("-"):
            continue
        key = re.fullmatch(r"`([^`]+)`", cells[0])
        include = re.fullmatch(r"every key of `([^`]+)`", cells[0])
        assert key or include, f"a row's key cell must be `key` or 'every key of `table`': {cells[0]!r}"
        typed = re.fullmatch(r"(.*?)\s*\[([^\[\]]+)\]", cells[1])  # "number [Hz]": the type, the unit
        type_, unit = (typed.group(1), typed.group(2)) if typed else (cells[1], "")
        for path in paths:
            rows.append(Row(path, key.group(1) if key else "*" + include.group(1), type_, unit, *cells[2:]))
    return rows, sections


@pytest.fixture(scope="module")
def reads():
    return reader_keys()


@pytest.fixture(scope="module")
def page():
    rows, sections = page_rows()
    keys = {(r.path, r.key) for r in rows if not r.key.startswith("*")}
    for r in rows:  # "every key of `vehicle`": that section's keys, as rows of this one
        if r.key.startswith("*"):
            keys |= {(r.path, k) for p, k in list(keys) if p == r.key[1:]}
    return rows, sections, keys


def test_the_page_names_every_key_the_reader_accepts(reads, page):
    _, sections, keys = page
    missing = []
    for path, key in reads:
        child = f"{path}.{key}" if path else key
        if (path, key) not in keys and child not in sections and child + "[]" not in sections:
            missing.append(f"{path or '(top level)'}: {key}")
    assert not missing, f"keys the reader accepts that docs/reference/scenario-file.md lacks: {missing}"


def test_the_page_names_no_key_the_reader_does_not_know(reads, page):
    _, sections, keys = page
    unknown = sorted(f"{p or '(top level)'}: {k}" for p, k in keys if (p, k) not in reads)
    assert not unknown, f"keys in docs/reference/scenario-file.md the reader does not accept: {unknown}"
    tables = {p for p, _ in reads} | {f"{p}.{k}".lstrip(".") for p, k in reads}
    stray = sorted(s for s in sections if s and s not in tables and s + "[]" not in tables)
    assert not stray, f"sections of tables the reader does not read: {stray}"


def container(doc: dict, path: str) -> dict:
    """The table at ``path`` in ``doc`` (an array's first item), created if absent."""
    node = doc
    for part in filter(None, path.split(".")):
        name = part.removesuffix("[]")
        if part.endswith("[]"):
            node = node[name][0]
        else:
            node = node.setdefault(name, {})
    return node


def same(a, b) -> bool:
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        return type(a) is type(b) and all(same(getattr(a, f.name), getattr(b, f.name)) for f in dataclasses.fields(a))
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return np.array_equal(np.asarray(a), np.asarray(b))
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    return a == b or (a != a and b != b)


def literal(cell: str):
    m = re.fullmatch(r"`(.+)`", cell)
    return tomllib.loads(f"v = {m.group(1)}")["v"] if m else None


def name(r: Row) -> str:
    return f"{r.path}.{r.key}".lstrip(".")


def key_rows(page):
    return [r for r in page[0] if not r.key.startswith("*")]


def test_every_stated_default_is_the_readers(page):
    checked, wrong = 0, []
    for r in key_rows(page):
        if not re.fullmatch(r"`(.+)`", r.default):
            continue
        doc = copy.deepcopy(base_for(r.path))
        container(doc, r.path).pop(r.key, None)
        left_out = parse(doc)
        container(doc, r.path)[r.key] = literal(r.default)
        if not same(left_out, parse(doc)):
            wrong.append(f"{name(r)} = {r.default}")
        checked += 1
    assert checked > 80, f"only {checked} defaults found in the page: is its table format still parsed?"
    assert not wrong, f"defaults in docs/reference/scenario-file.md the reader does not take: {wrong}"


def test_every_required_key_is_required(page):
    required = [r for r in key_rows(page) if r.default == "*required*"]
    assert len(required) >= 10
    for r in required:
        doc = copy.deepcopy(base_for(r.path))
        container(doc, r.path).pop(r.key)
        with pytest.raises(ScenarioError):
            parse(doc)


def test_the_sign_checks_are_the_readers(reads, page):
    wrong = []
    for r in key_rows(page):
        read = reads.get((r.path, r.key))
        positive, nonnegative = "`> 0`" in r.check, "`≥ 0`" in r.check
        if read is not None and "number" in read.how:
            if read.positive != positive or (read.nonnegative and not read.positive) != nonnegative:
                wrong.append(f"{name(r)}: the reader checks "
                             f"{'> 0' if read.positive else '>= 0' if read.nonnegative else 'no sign'}")
        for flag, bad in ((positive, 0), (nonnegative, -1)):
            if flag:
                doc = copy.deepcopy(base_for(r.path))
                container(doc, r.path)[r.key] = bad
                try:
                    parse(doc)
                    wrong.append(f"{name(r)} = {bad} is accepted")
                except ScenarioError:
                    pass
    assert not wrong, f"checks in docs/reference/scenario-file.md that are not the reader's: {wrong}"


def test_the_choices_are_the_readers(reads, page):
    wrong = []
    for r in key_rows(page):
        read = reads.get((r.path, r.key))
        stated = set(re.findall(r"`([^`]+)`", r.check.split("one of", 1)[1])) if "one of" in r.check else None
        if read is not None and (read.choices or stated) and read.choices != stated:
            wrong.append(f"{name(r)}: the reader takes one of {sorted(read.choices or [])}, the page says "
                         f"{sorted(stated or [])}")
    assert not wrong, wrong


def test_the_types_and_units_are_the_readers(reads, page):
    words = {"number": ("number", "integer"), "string": ("string",), "boolean": ("bool",), "vector": ("3 numbers",)}
    wrong = []
    for r in key_rows(page):
        read = reads.get((r.path, r.key))
        for how in read.how if read else ():
            if not any(w in r.type for w in words[how]):
                wrong.append(f"{name(r)}: read as {how}, the type says {r.type!r}")
        suffix = next((s for s in sorted(SUFFIX_UNITS, key=len, reverse=True) if r.key.endswith(s)), None)
        if suffix and not r.unit.startswith(SUFFIX_UNITS[suffix]):
            wrong.append(f"{name(r)}: the unit {r.unit!r} is not {SUFFIX_UNITS[suffix]}")
    assert not wrong, wrong
