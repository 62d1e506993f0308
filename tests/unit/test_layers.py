"""The three floors (DESIGN.md "Layers and processes"), read from the sources' imports with
``ast`` (nothing is executed): agents/ (the laws) < sim/ (the plant, the autopilot core, the
reference simulator) < bridge/ (all I/O). A module imports only its own floor and the floors
below; there is no cycle between or inside the packages; no package is imported for a side
effect; and the pure floors import no I/O library."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
FLOORS = {"agents": 1, "sim": 2, "bridge": 3}
# Libraries that do I/O, keep clocks or run threads: only bridge/ may use them.
IO_LIBRARIES = {"socket", "select", "selectors", "subprocess", "threading", "multiprocessing", "asyncio", "signal",
                "queue", "time", "logging", "json", "tomllib", "zenoh", "pymavlink", "matplotlib", "mavsdk"}


def module_name(path: Path) -> str:
    """``bridge/bus/wire.py`` -> ``bridge.bus.wire``; a package's ``__init__.py`` -> the package."""
    parts = path.relative_to(ROOT).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def modules() -> dict[str, Path]:
    """Every module of the three packages, subpackages included."""
    return {module_name(f): f for pkg in FLOORS for f in sorted((ROOT / pkg).rglob("*.py"))}


def imports(path: Path) -> list[tuple[str, int]]:
    """Every module name an import statement of the file names (anywhere in it), with its line."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            # "from pkg import mod" names the module pkg.mod when there is one
            out += [(f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in modules() else node.module, node.lineno)
                    for a in node.names]
    return out


def project_edges() -> dict[str, set[str]]:
    mods = modules()
    return {name: {m for m, _ in imports(path) if m in mods} for name, path in mods.items()}


def test_the_floors_exist_and_hold_modules():
    mods = modules()
    for pkg in FLOORS:
        assert sum(m.startswith(pkg + ".") for m in mods) >= 3, pkg


def upward_imports(name: str, path: Path) -> list[str]:
    """The imports of module ``name`` (file ``path``) that name a higher floor, or tests/benchmarks."""
    floor = FLOORS[name.split(".")[0]]
    bad = []
    for mod, line in imports(path):
        top = mod.split(".")[0]
        if (top in FLOORS and FLOORS[top] > floor) or top in ("tests", "benchmarks"):
            bad.append(f"{path.name}:{line} imports {mod}")
    return bad


def find_cycle(edges: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of the graph (module -> the modules it imports), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(node: str, path: list[str]) -> list[str] | None:
        state[node] = 1
        for nxt in sorted(edges.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state and (cycle := visit(nxt, path + [nxt])):
                return cycle
        state[node] = 2
        return None

    for node in sorted(edges):
        if node not in state and (cycle := visit(node, [node])):
            return cycle
    return None


@pytest.mark.parametrize("name", sorted(modules()))
def test_no_import_runs_upward(name):
    assert upward_imports(name, modules()[name]) == []


@pytest.mark.parametrize("name", sorted(m for m in modules() if m.split(".")[0] in ("agents", "sim")))
def test_the_pure_floors_do_no_io(name):
    bad = [(m, line) for m, line in imports(modules()[name]) if m.split(".")[0] in IO_LIBRARIES]
    assert not bad, f"{name} imports I/O libraries: {bad}"


def test_no_package_is_imported_for_a_side_effect():
    """Nothing imports a bare package of the project (only its modules or their names), and no
    __init__.py imports anything of the project: importing a package loads nothing else of it."""
    for name, path in modules().items():
        for mod, line in imports(path):
            assert mod not in FLOORS, f"{path.relative_to(ROOT)}:{line} imports the package {mod} itself"
        if path.name == "__init__.py":
            ours = [(m, line) for m, line in imports(path) if m.split(".")[0] in FLOORS]
            assert not ours, f"{path.relative_to(ROOT)} imports {ours}"


def test_there_is_no_import_cycle():
    assert find_cycle(project_edges()) is None


def test_the_checks_see_an_upward_import_and_a_cycle(tmp_path):
    fake = tmp_path / "fake.py"
    fake.write_text("import math\n\ndef f():\n    from bridge.bus.zenoh_bus import EstimateBus  # lazy, still upward\n"
                    "from sim import vehicle\n")
    assert upward_imports("sim.fake", fake) == ["fake.py:4 imports bridge.bus.zenoh_bus"]
    assert upward_imports("bridge.fake", fake) == []
    assert ("sim.vehicle", 5) in imports(fake)  # "from sim import vehicle" names the module
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None
