"""The command-line reference of the site (docs/hooks/cli_reference.py, generated at build time)
lists every subcommand and every option the parsers have, with their help, defaults and choices."""
from __future__ import annotations

import argparse
import importlib.util
from pathlib import Path

import pytest

from bridge.cli import SUBCOMMANDS, build_parser

ROOT = Path(__file__).resolve().parents[2]


def _hook():
    spec = importlib.util.spec_from_file_location("cli_reference", ROOT / "docs" / "hooks" / "cli_reference.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


HOOK = _hook()
PARSER, _ = build_parser()
TEXT = HOOK.render(PARSER)


def _all_parsers(parser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                yield from _all_parsers(child)


def _section(prog: str) -> str:
    """The text of the section headed by ``prog``, up to the next heading of any command."""
    lines = TEXT.splitlines()
    start = next(i for i, line in enumerate(lines) if line.lstrip("#").strip() == prog and line.startswith("#"))
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("#")), len(lines))
    return "\n".join(lines[start:end])


PARSERS = [p for p in _all_parsers(PARSER) if p is not PARSER]


def test_every_subcommand_has_a_section_and_a_row_in_the_index():
    progs = [p.prog for p in PARSERS]
    assert {f"formation {name}" for name in SUBCOMMANDS} <= set(progs)
    assert "formation scenario new" in progs and "formation scenario show" in progs  # nested ones too
    for prog in progs:
        assert any(line.startswith("#") and line.lstrip("#").strip() == prog for line in TEXT.splitlines()), prog
    for name in SUBCOMMANDS:
        assert f"[`formation {name}`](#formation-{name})" in TEXT


@pytest.mark.parametrize("parser", PARSERS, ids=lambda p: p.prog)
def test_every_option_of_a_subcommand_is_in_its_section(parser):
    section = _section(parser.prog)
    for action in parser._actions:
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        for flag in action.option_strings:
            assert f"<code>{flag}" in section or f", {flag}" in section, f"{parser.prog}: {flag} missing"
        if not action.option_strings:
            assert "(positional)" in section
        if action.help and action.help != argparse.SUPPRESS:
            first_words = " ".join(HOOK._cell(parser._get_formatter()._expand_help(action)).split()[:4])
            assert first_words.lower() in section.lower(), f"{parser.prog}: help of {action.dest} missing"
        if action.choices is not None:
            for choice in action.choices:
                assert f"<code>{choice}</code>" in section, f"{parser.prog}: choice {choice} missing"
        if action.nargs != 0 and action.default not in (None, [], argparse.SUPPRESS):
            assert f"<code>{HOOK._cell(action.default)}</code>" in section, f"{parser.prog}: default of {action.dest}"


def test_the_usage_lines_are_the_parsers():
    for parser in PARSERS:
        usage = parser.format_usage().removeprefix("usage: ").strip()
        assert usage in _section(parser.prog)


def test_a_flag_the_parser_does_not_have_is_not_listed():
    """The check above could not fail if the page listed everything: a made-up flag is absent."""
    assert "--no-such-flag" not in TEXT
    extra = argparse.ArgumentParser(prog="formation")
    sub = extra.add_subparsers(dest="command")
    sub.add_parser("simulate", help="x").add_argument("--brand-new", help="a new option")
    assert "--brand-new" in HOOK.render(extra) and "--brand-new" not in TEXT


def test_the_hook_adds_the_page_to_the_site():
    pytest.importorskip("mkdocs", reason="the docs extra (.ci/run builds the site after the tests)")
    from mkdocs.config import load_config
    from mkdocs.structure.files import get_files

    config = load_config(str(ROOT / "mkdocs.yml"))
    config.plugins._current_plugin = None  # as MkDocs sets it while it runs the hooks
    assert str(ROOT / "docs" / "hooks" / "cli_reference.py") in [str(Path(h).resolve()) for h in config["hooks"]]
    files = HOOK.on_files(get_files(config), config)
    page = files.get_file_from_path("reference/cli.md")
    assert page is not None and page.content_string == TEXT
    assert "reference/cli.md" in str(config["nav"])
