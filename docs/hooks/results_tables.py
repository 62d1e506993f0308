"""MkDocs hook: the Results pages' tables, rendered at build time from the benchmarks' JSON.

A page writes a marker where a table goes::

    <!-- results: data/fidelity.json -->          every table of the file
    <!-- results: data/fidelity.json#table5 -->   the table named "table5"

and the hook replaces it with a line saying where the figures come from (the command that
printed them, the date, the commit, the machine and its load) and the tables as Markdown. The
path is relative to the page. A missing file, a missing table or a file that is not a
results file fails the build: a page never shows a table that is not its data.

The JSON file, as the benchmarks write it (benchmarks/results_data.py)::

    {"command": "python benchmarks/fidelity_table.py --json docs/results/data/fidelity.json",
     "date": "2026-12-23T15:40:00Z", "commit": "0ac8dbd...",
     "machine": {"cores": 2, "python": "3.11.7", "platform": "Linux-...",
                 "load": {"busy_pct": 71.0, "idle_pct": 25.0, "steal_pct": 4.0}},
     "tables": [{"name": "table5", "title": "...", "columns": ["follower", "x, s", ...],
                 "rows": [[1, 0.156, ...], ...], "null": "never", "formats": {"x, s": ".3f"}}],
     ...any raw figures besides}

Numbers are formatted with the column's format in ``formats`` (default: 4 significant
digits), ``null`` cells with the table's ``null`` text (default "-"); a column of numbers is
right-aligned, as is a column with a format.

mkdocs.yml: ``hooks: [docs/hooks/results_tables.py]``.
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

try:
    from mkdocs.exceptions import PluginError
except ImportError:  # the unit tests run without mkdocs installed
    class PluginError(Exception):
        """Stands in for mkdocs.exceptions.PluginError."""

MARKER = re.compile(r"<!--\s*results:\s*(?P<path>[^#\s]+?)(?:#(?P<table>[\w.-]+))?\s*-->")
PROVENANCE_KEYS = ("command", "date", "commit", "machine", "tables")


def _cell(value, fmt: str | None, null: str) -> str:
    if value is None:
        return null
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, (int, float)):
        if isinstance(value, float) and not math.isfinite(value):
            return null
        if fmt:
            return format(value, fmt)
        return str(value) if isinstance(value, int) else format(value, ".4g")
    return str(value).replace("|", "\\|").replace("\n", " ")


def _numeric(rows: list[list], i: int) -> bool:
    vals = [r[i] for r in rows if i < len(r) and r[i] is not None]
    return bool(vals) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals)


def render_table(table: dict) -> str:
    """One table of a results file as Markdown: its title (if any) in bold, then the table,
    then its note (if any)."""
    columns = [str(c) for c in table["columns"]]
    rows = table["rows"]
    for k, r in enumerate(rows):
        if len(r) != len(columns):
            raise PluginError(f"table {table.get('name')!r}: row {k} has {len(r)} cells for {len(columns)} columns")
    formats = table.get("formats", {})
    null = table.get("null", "-")
    right = [_numeric(rows, i) or columns[i] in formats for i in range(len(columns))]
    lines = []
    if table.get("title"):
        lines += [f"**{table['title']}**", ""]
    lines.append("| " + " | ".join(c.replace("|", "\\|") for c in columns) + " |")
    lines.append("| " + " | ".join("---:" if r else "---" for r in right) + " |")
    for r in rows:
        lines.append("| " + " | ".join(_cell(v, formats.get(c), null) for v, c in zip(r, columns)) + " |")
    if table.get("note"):
        lines += ["", str(table["note"])]
    return "\n".join(lines)


def provenance(data: dict, link: str | None = None) -> str:
    """Where a results file's figures come from, in one line; link: the file, as the page links it."""
    m = data["machine"]
    platform = str(m.get("platform", "?")).split("-with-")[0]
    machine = f"{m.get('cores', '?')} cores, Python {m.get('python', '?')}, {platform}"
    load = m.get("load")
    if load:
        machine += (f"; its CPU {load.get('busy_pct', '?')}% busy during the run, "
                    f"{load.get('steal_pct', '?')}% stolen by the host")
    if m.get("loadavg"):
        machine += f", load average {m['loadavg'][0]:.1f} at the start"
    date = str(data["date"]).replace("T", " ").replace("Z", " UTC")
    dirty = " (with uncommitted changes)" if str(data["commit"]).endswith("-dirty") else ""
    raw = f" ([JSON]({link}))" if link else ""
    return (f"*Printed by `{data['command']}` on {date} at commit `{str(data['commit'])[:7]}`{dirty}; "
            f"machine: {machine}.*{raw}")


def render(data: dict, table: str | None = None, source: str = "", first: bool = True,
           link: str | None = None) -> str:
    """A results file (or one of its tables) as Markdown, its provenance line first (or, if the
    page has already shown it, a short line naming the same run)."""
    missing = [k for k in PROVENANCE_KEYS if k not in data]
    if missing:
        raise PluginError(f"{source}: not a results file (no {', '.join(missing)})")
    tables = data["tables"]
    if table is not None:
        tables = [t for t in tables if t.get("name") == table]
        if not tables:
            names = ", ".join(str(t.get("name")) for t in data["tables"])
            raise PluginError(f"{source}: no table {table!r} (it has: {names})")
    head = provenance(data, link) if first else f"*From the same run of `{data['command']}`.*"
    return "\n\n".join([head, *(render_table(t) for t in tables)])


def replace_markers(markdown: str, page_dir: Path) -> str:
    """Every results marker of a page's Markdown replaced by its tables; paths relative to
    page_dir. The first marker of a file on the page says where its figures come from in full."""
    seen: set[Path] = set()

    def sub(match: re.Match) -> str:
        path = page_dir / match["path"]
        if not path.is_file():
            raise PluginError(f"results marker {match[0]!r}: no file {path}")
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as exc:
            raise PluginError(f"{path}: not JSON: {exc}") from None
        first = path.resolve() not in seen
        seen.add(path.resolve())
        return render(data, match["table"], str(path), first, match["path"])
    return MARKER.sub(sub, markdown)


def on_page_markdown(markdown: str, page, config, files, **kwargs) -> str:
    """MkDocs event: the page's markers replaced by its tables."""
    src = getattr(page.file, "abs_src_path", None)
    if not src or "<!--" not in markdown:
        return markdown
    return replace_markers(markdown, Path(src).parent)
