"""The layers (docs/design/layers.md), read from the sources' imports with ``ast`` (nothing is
executed). The three floors: agents/ (the laws) < sim/ (the plant, the autopilot core, the
reference simulator) < bridge/ (all I/O); a module imports only its own floor and the floors
below; there is no cycle between or inside the packages; no package is imported for a side
effect; and the pure floors import no I/O library. Inside bridge/ the subpackages are layered
too (mavlink, bus, runs, scenario < nodes < swarm < cli < api, pytest_plugin, lab): none imports a
higher one, mavlink/ imports no zenoh and bus/ no pymavlink."""
from __future__ import annotations

import ast
import functools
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


@functools.cache
def modules() -> dict[str, Path]:
    """Every module of the three packages, subpackages included."""
    return {module_name(f): f for pkg in FLOORS for f in sorted((ROOT / pkg).rglob("*.py"))}


def imports(path: Path) -> list[tuple[str, int]]:
    """Every module name an import statement of the file names (anywhere in it), with its line."""
    out = []
    tree = ast.parse(path.read_text(), str(path))
    for node in ast.walk(tree):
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


# ------------------------------------------------------------------------- inside bridge/

# The layer of each part of bridge/ (lowest first): a part imports only its own layer and lower ones.
BRIDGE_LAYERS = {"mavlink": 1, "bus": 1, "runs": 1, "scenario": 1, "nodes": 2, "swarm": 3, "cli": 4,
                 "api": 5, "pytest_plugin": 5, "lab": 5}
# Third-party libraries a part of bridge/ must not import: the MAVLink side knows no Zenoh, the
# estimate bus no MAVLink.
BRIDGE_FORBIDDEN = {"mavlink": {"zenoh"}, "bus": {"pymavlink"}}


def bridge_part(name: str) -> str | None:
    """``bridge.nodes.agent`` -> ``nodes``; ``bridge.api`` -> ``api``; ``bridge`` itself -> None."""
    parts = name.split(".")
    return parts[1] if parts[0] == "bridge" and len(parts) > 1 else None


def bridge_violations(name: str, path: Path) -> list[str]:
    """The imports of bridge module ``name`` (file ``path``) that break a rule inside bridge/."""
    part = bridge_part(name)
    if part is None:
        return []
    bad = []
    for mod, line in imports(path):
        other = bridge_part(mod)
        if mod.split(".")[0] in BRIDGE_FORBIDDEN.get(part, ()):
            bad.append(f"{path.name}:{line} imports {mod} ({part}/ must not)")
        elif other in BRIDGE_LAYERS and BRIDGE_LAYERS[other] > BRIDGE_LAYERS[part]:
            bad.append(f"{path.name}:{line} imports {mod} ({other}/ is above {part}/)")
    return bad


def test_every_part_of_bridge_has_a_layer():
    parts = {bridge_part(m) for m in modules()} - {None}
    assert parts == set(BRIDGE_LAYERS), parts ^ set(BRIDGE_LAYERS)


@pytest.mark.parametrize("name", [m for m in sorted(modules()) if bridge_part(m)])
def test_no_import_inside_bridge_runs_upward(name):
    assert bridge_violations(name, modules()[name]) == []


def test_the_bridge_checks_see_each_rule_broken(tmp_path):
    fake = tmp_path / "fake.py"
    fake.write_text("import zenoh\nfrom pymavlink import mavutil\nfrom bridge.swarm.ports import HOST\n"
                    "from bridge.cli import main\n\ndef f():\n    import bridge.cli.agent\n")
    assert bridge_violations("bridge.mavlink.fake", fake) == [
        "fake.py:1 imports zenoh (mavlink/ must not)",
        "fake.py:3 imports bridge.swarm.ports (swarm/ is above mavlink/)",
        "fake.py:4 imports bridge.cli (cli/ is above mavlink/)",
        "fake.py:7 imports bridge.cli.agent (cli/ is above mavlink/)"]
    assert bridge_violations("bridge.bus.fake", fake)[0] == "fake.py:2 imports pymavlink (bus/ must not)"
    assert bridge_violations("bridge.nodes.fake", fake) == [
        "fake.py:3 imports bridge.swarm.ports (swarm/ is above nodes/)",
        "fake.py:4 imports bridge.cli (cli/ is above nodes/)",
        "fake.py:7 imports bridge.cli.agent (cli/ is above nodes/)"]
    # an import inside a function runs upward all the same
    assert bridge_violations("bridge.swarm.fork_server", fake) == [
        "fake.py:4 imports bridge.cli (cli/ is above swarm/)",
        "fake.py:7 imports bridge.cli.agent (cli/ is above swarm/)"]
    assert bridge_violations("bridge.cli.fake", fake) == []
    assert bridge_violations("bridge.api", fake) == []
