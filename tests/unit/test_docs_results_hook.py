"""docs/hooks/results_tables.py: a results marker becomes the JSON's table, with where it comes from;
and every marker of the committed Results pages renders from a committed data file."""
from __future__ import annotations

import importlib.util
import json
import re
from pathlib import Path
from types import SimpleNamespace

import pytest

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "results"


def _hook():
    spec = importlib.util.spec_from_file_location("results_tables", ROOT / "docs" / "hooks" / "results_tables.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


hook = _hook()

SMALL = {
    "command": "python benchmarks/fidelity_table.py --json docs/results/data/fidelity.json",
    "date": "2026-12-23T15:40:00Z",
    "commit": "0123456789abcdef0123456789abcdef01234567",
    "machine": {"cores": 2, "python": "3.11.7", "platform": "Linux-6.1-x86_64",
                "loadavg": [3.05, 4.12, 7.73], "load": {"busy_pct": 71.5, "idle_pct": 24.0, "steal_pct": 4.5}},
    "tables": [
        {"name": "table5", "title": "Table 5", "columns": ["follower", "axis", "ours", "paper"],
         "rows": [[1, "x", 0.15625, 0.185], [2, "y | z", None, 0.543]], "formats": {"ours": ".3f"},
         "null": "never"},
        {"name": "other", "columns": ["a", "b"], "rows": [["yes", True]]},
    ],
}


def _page(tmp_path: Path, text: str, data: dict | str = SMALL) -> tuple[str, SimpleNamespace]:
    (tmp_path / "data").mkdir(exist_ok=True)
    (tmp_path / "data" / "small.json").write_text(data if isinstance(data, str) else json.dumps(data))
    page = tmp_path / "page.md"
    page.write_text(text)
    return text, SimpleNamespace(file=SimpleNamespace(abs_src_path=str(page)))


def test_a_marker_becomes_the_named_table_with_its_provenance(tmp_path):
    text, page = _page(tmp_path, "# Fidelity\n\n<!-- results: data/small.json#table5 -->\n\nAfter.\n")
    out = hook.on_page_markdown(text, page, None, None)
    assert "<!--" not in out
    assert out.startswith("# Fidelity\n\n*Printed by `python benchmarks/fidelity_table.py --json")
    assert "on 2026-12-23 15:40:00 UTC at commit `0123456`;" in out
    assert "2 cores, Python 3.11.7, Linux-6.1-x86_64" in out
    assert "its CPU 71.5% busy during the run, 4.5% stolen by the host, load average 3.0 at the start" in out
    assert out.count("([JSON](data/small.json))") == 1  # the raw file, linked as the page names it
    lines = out.splitlines()
    head = lines.index("| follower | axis | ours | paper |")
    assert lines[head + 1] == "| ---: | --- | ---: | ---: |"  # numbers right-aligned
    assert lines[head + 2] == "| 1 | x | 0.156 | 0.185 |"  # the column's format; 4 significant digits by default
    assert lines[head + 3] == "| 2 | y \\| z | never | 0.543 |"  # null: the table's text; a pipe escaped
    assert "| a | b |" not in out  # only the table named
    assert out.endswith("After.\n")


def test_a_marker_without_a_name_renders_every_table(tmp_path):
    text, page = _page(tmp_path, "<!-- results: data/small.json -->")
    out = hook.on_page_markdown(text, page, None, None)
    assert "**Table 5**" in out and "| a | b |" in out and "| yes | yes |" in out
    assert out.count("*Printed by") == 1


def test_a_second_marker_of_the_same_file_names_the_run_in_short(tmp_path):
    text, page = _page(tmp_path, "<!-- results: data/small.json#table5 -->\n\n<!--results: data/small.json#other-->\n")
    out = hook.on_page_markdown(text, page, None, None)
    assert out.count("*Printed by") == 1
    assert "*From the same run of `python benchmarks/fidelity_table.py --json" in out
    assert out.index("| follower |") < out.index("*From the same run") < out.index("| a | b |")


def test_a_file_written_from_a_changed_tree_says_so(tmp_path):
    text, page = _page(tmp_path, "<!-- results: data/small.json#other -->", {**SMALL, "commit": SMALL["commit"] + "-dirty"})
    assert "at commit `0123456` (with uncommitted changes);" in hook.on_page_markdown(text, page, None, None)


def test_a_page_without_markers_is_left_alone(tmp_path):
    text, page = _page(tmp_path, "# Plain\n\n<!-- a comment -->\n")
    assert hook.on_page_markdown(text, page, None, None) == text


@pytest.mark.parametrize("marker, data, message", [
    ("<!-- results: data/missing.json -->", SMALL, "no file"),
    ("<!-- results: data/small.json#nope -->", SMALL, "no table 'nope' (it has: table5, other)"),
    ("<!-- results: data/small.json -->", {"tables": []}, "not a results file (no command, date, commit, machine)"),
    ("<!-- results: data/small.json -->", "{not json", "not JSON"),
    ("<!-- results: data/small.json -->", {**SMALL, "tables": [{"name": "t", "columns": ["a"], "rows": [[1, 2]]}]},
     "row 0 has 2 cells for 1 columns"),
])
def test_what_cannot_be_rendered_fails_the_build(tmp_path, marker, data, message):
    text, page = _page(tmp_path, marker, data)
    with pytest.raises(hook.PluginError, match=re.escape(message)):
        hook.on_page_markdown(text, page, None, None)


def test_every_marker_of_the_results_pages_renders_from_a_committed_file():
    markers = [(p, m) for p in sorted(RESULTS.glob("*.md")) for m in hook.MARKER.finditer(p.read_text())]
    assert markers, "the Results pages render their tables from docs/results/data/"
    for page, m in markers:
        out = hook.replace_markers(m[0], page.parent)
        assert out.startswith("*Printed by `python benchmarks/"), (page.name, m[0])
        assert "\n| " in out, (page.name, m[0])


def test_every_data_file_says_where_it_comes_from():
    files = sorted((RESULTS / "data").glob("*.json"))
    assert files
    for f in files:
        data = json.loads(f.read_text())
        assert re.fullmatch(r"[0-9a-f]{40}", data["commit"]), f"{f.name}: written from a work tree with changes"
        assert re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", data["date"]), f.name
        assert data["command"].startswith("python benchmarks/") and "--json" in data["command"], f.name
        assert {"cores", "python", "platform"} <= set(data["machine"]), f.name
        for t in data["tables"]:
            hook.render_table(t)  # raises on a malformed table
