"""Every command of README.md and of docs/guide/*.md runs, so the examples cannot rot.

The pages are read when the tests are collected, so this covers whatever they hold. A command
is a line of a fenced ```bash, ```sh, ```shell or ```console block (console: the lines after a
``$ `` prompt) that starts with ``formation`` or ``python -m bridge.cli`` (``a && b``: each;
a trailing backslash continues the line; ``# ...`` is a comment). Each distinct command, in the
order of README.md then the guides (by file name), is:

- parsed by the command line's parser (``bridge.cli.build_parser``), skipped ones included;
- run, unless SKIP below says why not, in one working directory shared by all (so a command
  may use a file an earlier one wrote: ``scenario new -o s16.toml`` then ``simulate s16.toml``),
  with ``examples/`` of the repository and the files of FIXTURES in it, and asserted to exit 0.
  WORKERS commands run at once, in page order, except that a command runs after every command
  that writes a path it names (``-o``, ``--out``, ``--plot DIR``, ``certs DIR``), even a later
  one (a page may run "your file" before showing how to make it); one with a placeholder runs
  after all the commands before it.

For time, ``--duration`` is set to DURATION_S wherever the subcommand takes it (replaced if
the command gives one), and a subcommand that takes ``--port-base`` gets ``--port-base 0``
(free ports) unless it gives one; a ``run`` without ``--out`` gets its own
``runs/<scenario>-docs<i>`` (the default is by the second, and two run at once). An argument with a ``<placeholder>`` (``runs/paper-<time>``)
is the newest path in the working directory it matches with the placeholder as ``*``.
"""
from __future__ import annotations

import argparse
import contextlib
import io
import re
import shlex
import subprocess
import sys
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import pytest

from bridge.cli import build_parser

ROOT = Path(__file__).resolve().parents[2]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs" / "guide").glob("*.md"))]
FENCES = {"bash", "sh", "shell", "console"}
DURATION_S = "0.2"
TIMEOUT_S = 240
WORKERS = 2  # commands at once: a swarm spends much of its time waiting on its processes
# Files a page may tell the reader to write with something other than a formation command.
FIXTURES = {"slots.csv": "x,y,z\n10,0,0\n0,10,0\n-10,0,0\n0,-10,0\n"}
LINKED = ("examples",)  # the repository's directories a command may name, relative to its root
# (pattern on the command, "formation ..." form; why it is not run here). Still parsed.
SKIP = [
    (r"--vehicles\b", "several hosts: part of a swarm whose other vehicles fly on another host, through "
                      "a Zenoh router (tests/integration/test_multihost.py runs that on one machine)"),
    (r"^formation router\b", "a Zenoh router serves until stopped, on a lab host's address "
                             "(tests/integration/test_zenoh_security.py starts one)"),
    (r"^formation report (\S*host|.*\$)", "merges the directories of the several-hosts runs, which are not run here"),
    (r"--dask\b", "a Dask cluster at the page's own address (tests/integration/test_montecarlo_dask.py starts a "
                  "local one of two workers)"),
    (r"^formation campaign (?!.*--engine reference)",
     "a swarm campaign is one real lockstep swarm per condition (the default matrix: 14, about 2 minutes at "
     "any duration); tests/integration/test_campaign.py runs the swarm engine"),
]


@dataclass(frozen=True)
class Command:
    page: str
    line: int
    argv: tuple[str, ...]  # after "formation"

    @property
    def text(self) -> str:
        return "formation " + shlex.join(self.argv)


def fenced_lines(path: Path):
    """(line number, text) of the command lines of a page's shell blocks, continuations joined."""
    lang, pending, start = None, "", 0
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        fence = re.match(r"^\s*```+\s*([\w-]*)", line)
        if fence:
            lang = None if lang is not None else (fence.group(1).lower() or "")
            continue
        if lang not in FENCES:
            continue
        text = line.strip()
        if lang == "console":
            if not (text.startswith("$ ") or pending):
                continue
            text = text[2:] if text.startswith("$ ") else text
        elif text.startswith("$ "):
            text = text[2:]
        if not pending:
            start = n
        if text.endswith("\\"):
            pending += text[:-1] + " "
            continue
        yield start, pending + text
        pending = ""


def commands() -> list[Command]:
    seen, out = set(), []
    for page in PAGES:
        if not page.exists():
            continue
        for n, text in fenced_lines(page):
            try:
                tokens = shlex.split(text, comments=True)
            except ValueError:
                continue  # not a command line (an unbalanced quote in shell code around one)
            parts, current = [], []
            for tok in tokens + ["&&"]:
                if tok in ("&&", ";"):
                    parts.append(current)
                    current = []
                else:
                    current.append(tok)
            for part in parts:
                if part[:1] == ["formation"]:
                    argv = tuple(part[1:])
                elif len(part) > 2 and re.fullmatch(r"python3?", part[0]) and part[1:3] == ["-m", "bridge.cli"]:
                    argv = tuple(part[3:])
                else:
                    continue
                if argv not in seen:
                    seen.add(argv)
                    out.append(Command(str(page.relative_to(ROOT)), n, argv))
    return out


COMMANDS = commands()


def parser_of(argv) -> tuple[argparse.ArgumentParser, argparse.ArgumentParser]:
    """The whole parser and the (sub)parser the command's words lead to."""
    built = build_parser()
    parser = built[0] if isinstance(built, tuple) else built
    p = parser
    for word in argv:
        sub = next((a for a in p._actions if isinstance(a, argparse._SubParsersAction)), None)
        if sub is None or word not in sub.choices:
            break
        p = sub.choices[word]
    return parser, p


def options(p: argparse.ArgumentParser) -> set[str]:
    return {o for a in p._actions for o in a.option_strings}


def with_option(argv: list[str], flag: str, value: str, replace: bool) -> list[str]:
    if flag in argv:
        if replace:
            i = argv.index(flag)
            argv[i + 1] = value
        return argv
    for i, a in enumerate(argv):
        if a.startswith(flag + "="):
            if replace:
                argv[i] = f"{flag}={value}"
            return argv
    return argv + [flag, value]


def skip_reason(c: Command) -> str | None:
    return next((why for pattern, why in SKIP if re.search(pattern, c.text)), None)


def parse_error(c: Command) -> str | None:
    """What the command line's parser says of the command (None: it parses)."""
    parser, _ = parser_of(c.argv)
    shown = [("0" if a.startswith("$") else a) for a in c.argv]  # shell variables: any value parses
    err = io.StringIO()
    with contextlib.redirect_stderr(err):
        try:
            parser.parse_args(shown)
        except SystemExit as exc:
            return (err.getvalue() or f"exit {exc.code}") if exc.code else None
    return None


def prepared(c: Command, index: int) -> list[str]:
    """The command's words as this test runs them (module docstring): a short duration, free
    ports, its own run directory."""
    _, sub = parser_of(c.argv)
    argv = list(c.argv)
    if "--duration" in options(sub):
        argv = with_option(argv, "--duration", DURATION_S, replace=True)
    if "--port-base" in options(sub):
        argv = with_option(argv, "--port-base", "0", replace=False)
    if argv[:1] == ["run"] and "--out" not in argv and len(argv) > 1:
        # runs/<scenario>-<time>, as the default, but one of its own: two runs at once in one second
        argv += ["--out", f"runs/{Path(argv[1]).stem}-docs{index}"]
    return argv


OUTPUT_FLAGS = ("-o", "--out", "--output", "--plot")


def outputs(argv: list[str]) -> set[str]:
    """The paths a command writes that a later one may name."""
    out = {argv[i + 1] for i, a in enumerate(argv[:-1]) if a in OUTPUT_FLAGS and not argv[i + 1].startswith("-")}
    if argv[:1] == ["certs"] and len(argv) > 1:
        out.add(argv[1])
    return {o.rstrip("/") for o in out}


def resolve(argv: list[str], workdir: Path) -> list[str]:
    """A <placeholder> argument: the newest path of the working directory it matches."""
    argv = list(argv)
    for i, a in enumerate(argv):
        if re.search(r"<[^>]+>", a):
            matches = sorted(workdir.glob(re.sub(r"<[^>]+>", "*", a)), key=lambda p: p.stat().st_mtime)
            if not matches:
                raise AssertionError(f"nothing in the working directory matches {a} (an earlier command of the "
                                     "pages should have written it)")
            argv[i] = str(matches[-1].relative_to(workdir))
    return argv


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> dict[Command, tuple[list[str], int, str]]:
    """Every command that is to run, run: WORKERS at a time, each after the commands that write
    what it names (a placeholder: after every one before it). Command -> (argv, exit code, stderr)."""
    workdir = tmp_path_factory.mktemp("docs_commands")
    for name in LINKED:
        (workdir / name).symlink_to(ROOT / name)
    for name, text in FIXTURES.items():
        (workdir / name).write_text(text)
    jobs = [c for c in COMMANDS if skip_reason(c) is None and parse_error(c) is None]

    def one(c: Command, argv: list[str], deps: list[Future]):
        for d in deps:
            d.result()
        try:
            argv = resolve(argv, workdir)
        except AssertionError as exc:
            return argv, -1, str(exc)
        try:
            proc = subprocess.run([sys.executable, "-m", "bridge.cli", *argv], cwd=workdir, capture_output=True,
                                  text=True, timeout=TIMEOUT_S, stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            return argv, -1, f"did not end within {TIMEOUT_S} s"
        return argv, proc.returncode, proc.stderr

    argvs = {c: prepared(c, i) for i, c in enumerate(jobs)}
    written = {c: outputs(argvs[c]) for c in jobs}
    placeholder = {c: any(re.search(r"<[^>]+>", a) for a in argvs[c]) for c in jobs}

    def writers(c: Command) -> list[Command]:
        names = {a.split(":")[0].rstrip("/") for a in argvs[c]}
        return [w for w in jobs if w != c and any(n == o or n.startswith(o + "/") for n in names for o in written[w])]

    order: list[Command] = []  # page order, each command after the ones that write what it names
    waiting = list(jobs)
    while waiting:
        ready = next((c for c in waiting if all(w in order for w in writers(c))), waiting[0])  # a cycle: page order
        order.append(ready)
        waiting.remove(ready)
    futures: dict[Command, Future] = {}
    with ThreadPoolExecutor(max_workers=WORKERS) as pool:
        for i, c in enumerate(order):
            deps = order[:i] if placeholder[c] else [w for w in writers(c) if w in futures]
            futures[c] = pool.submit(one, c, argvs[c], [futures[d] for d in deps])
        return {c: f.result() for c, f in futures.items()}


def test_the_pages_have_commands():
    assert COMMANDS, "no formation command in README.md or docs/guide/*.md: is the fence language one of " \
                     f"{sorted(FENCES)}?"
    assert any(c.page == "README.md" for c in COMMANDS), "README.md's tour has no command this test finds"


@pytest.mark.parametrize("command", COMMANDS, ids=[f"{c.page}:{c.line}" for c in COMMANDS])
def test_command_parses(command: Command):
    error = parse_error(command)
    assert error is None, f"{command.page}:{command.line}: `{command.text}` does not parse: {error}"


@pytest.mark.parametrize("command", COMMANDS, ids=[f"{c.page}:{c.line}" for c in COMMANDS])
def test_command_runs(command: Command, results):
    why = skip_reason(command)
    if why:
        pytest.skip(f"not run: {why}")
    if command not in results:
        pytest.fail("it does not parse (test_command_parses)")
    argv, code, stderr = results[command]
    assert code == 0, f"{command.page}:{command.line}: `formation {shlex.join(argv)}` exited {code}:\n{stderr[-3000:]}"
