"""MkDocs hook: the command-line reference, generated from the argparse parsers at build time.

``mkdocs build`` calls :func:`on_files`, which adds the virtual page ``reference/cli.md``
rendered by :func:`render` from ``bridge.cli.build_parser()``: every subcommand (nested ones
too, such as ``formation scenario new``) with its help and usage, and every option with its
argument, default, choices and help. Nothing of it is written by hand, so it cannot drift from
the parsers; ``tests/unit/test_docs_cli_reference.py`` checks that it lists everything. The
committed ``docs/reference/cli.md`` is only a stub for readers of the repository (it says where
the page comes from); the generated page replaces it.
"""
from __future__ import annotations

import argparse
import html

PAGE = "reference/cli.md"

INTRO = """# Command line

Every subcommand of `formation`, with every option: generated from the parsers
(`bridge.cli.build_parser()`) each time the site is built, so it is what
`formation COMMAND --help` prints, laid out as tables. An option marked *repeatable* may be given
more than once.

"""


def _cell(text: str) -> str:
    """Plain text for a Markdown table cell: no HTML, no column breaks, one line."""
    return html.escape(" ".join(str(text).split()), quote=False).replace("|", "&#124;")


def _code(text: str) -> str:
    return "<code>" + _cell(text) + "</code>"


def _subparsers(parser: argparse.ArgumentParser) -> argparse._SubParsersAction | None:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            return action
    return None


def _help_text(parser: argparse.ArgumentParser, action: argparse.Action) -> str:
    if action.help is None or action.help == argparse.SUPPRESS:
        return ""
    return parser._get_formatter()._expand_help(action)


def _argument(action: argparse.Action) -> str:
    if action.nargs == 0:
        return ""
    if action.metavar is not None:
        metavar = action.metavar if isinstance(action.metavar, str) else " ".join(action.metavar)
    elif action.choices is not None:
        metavar = "{" + ",".join(map(str, action.choices)) + "}"
    elif action.option_strings:
        metavar = action.dest.upper()
    else:
        metavar = action.dest
    if action.nargs == "+":
        return f"{metavar} [{metavar} ...]"
    if action.nargs == "*":
        return f"[{metavar} ...]"
    if action.nargs == "?":
        return f"[{metavar}]"
    return metavar


def _default(action: argparse.Action) -> str:
    default = action.default
    if action.nargs == 0 or default is None or default == argparse.SUPPRESS or default == []:
        return ""
    return _code(repr(default) if isinstance(default, str) and default == "" else default)


def _sentence(text: str) -> str:
    text = text.strip()
    if not text:
        return ""
    text = text[0].upper() + text[1:]
    return text if text.endswith((".", ")", "!", "?")) and not text.endswith("e.g.)") else text + "."


def _rows(parser: argparse.ArgumentParser) -> list[str]:
    rows = []
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        if action.option_strings:
            argument = "" if action.choices is not None else _argument(action)
            flag = _code(", ".join(action.option_strings) + (" " + argument if argument else ""))
        else:
            flag = _code(_argument(action)) + " (positional)"
        help_text = _help_text(parser, action)
        parts = [_sentence(_cell(help_text))] if help_text else []
        if action.help == argparse.SUPPRESS:
            parts.append("*(Hidden from --help.)*")
        if action.choices is not None:
            parts.append("One of " + ", ".join(_code(c) for c in action.choices) + ".")
        default = _default(action)
        if default:
            parts.append(f"Default: {default}.")
        if isinstance(action, argparse._AppendAction) and "repeatable" not in help_text:
            parts.append("*Repeatable.*")
        rows.append(f"| {flag} | {' '.join(parts)} |")
    return rows


def _section(parser: argparse.ArgumentParser, name: str, help_text: str, level: int) -> list[str]:
    out = [f"{'#' * level} {parser.prog}", ""]
    if help_text:
        out += [_sentence(_cell(help_text)), ""]
    usage = parser.format_usage().removeprefix("usage: ").strip()
    out += ["```text", usage, "```", ""]
    rows = _rows(parser)
    if rows:
        out += ["| Option | What it does |", "| --- | --- |", *rows, ""]
    sub = _subparsers(parser)
    if sub is not None:
        helps = {a.dest: a.help for a in sub._choices_actions}
        for child_name, child in sub.choices.items():
            out += _section(child, child_name, helps.get(child_name, ""), level + 1)
    return out


def commands(parser: argparse.ArgumentParser):
    """Yield (prog, parser) for every parser under ``parser``, itself excluded."""
    sub = _subparsers(parser)
    if sub is None:
        return
    for child in sub.choices.values():
        yield child.prog, child
        yield from commands(child)


def render(parser: argparse.ArgumentParser | None = None) -> str:
    """The Markdown of the command-line reference (``parser``: ``bridge.cli.build_parser()``'s)."""
    if parser is None:
        from bridge.cli import build_parser
        parser, _ = build_parser()
    sub = _subparsers(parser)
    helps = {a.dest: a.help for a in sub._choices_actions}
    out = [INTRO.rstrip(), "", "| Command | What it does |", "| --- | --- |"]
    for name in sub.choices:
        anchor = f"formation-{name}"
        out.append(f"| [`formation {name}`](#{anchor}) | {_cell(helps.get(name, ''))} |")
    out.append("")
    for name, child in sub.choices.items():
        out += _section(child, name, helps.get(name, ""), 2)
    return "\n".join(out).rstrip() + "\n"


def on_files(files, config):
    """Add the generated page to the site (MkDocs event)."""
    from mkdocs.structure.files import File

    existing = files.get_file_from_path(PAGE)
    if existing is not None:  # never a hand-written copy: the generated page wins
        files.remove(existing)
    files.append(File.generated(config, PAGE, content=render()))
    return files
