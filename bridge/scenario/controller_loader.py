"""A user's controller class, found by name: ``--controller MODULE:CLASS`` (or ``FILE.py:CLASS``)
and a scenario's ``[controller]`` entry.

``MODULE:CLASS`` imports MODULE the way Python does (the current directory first, then
sys.path and $PYTHONPATH); ``FILE.py:CLASS`` loads the file (relative to the current directory,
or for a scenario file's entry to the scenario file's directory). CLASS may be dotted
(``Outer.Inner``). The class is checked against the controller interface (agents/controller.py
``check_controller_class``) before anything starts; every problem raises ``ControllerLoadError``
(a ScenarioError) naming the reference and what is wrong.

Agent processes load the same class: the launcher gives them the canonical reference (a file's
absolute path) and, for a module, the directory it was imported from on $PYTHONPATH
(``child_python_path``), so a child started anywhere finds what the launcher found.
"""
from __future__ import annotations

import hashlib
import importlib
import importlib.util
import math
import os
import sys
from pathlib import Path

from agents.controller import check_controller_class
from sim.scenario import ControllerChoice, ControllerEntry, ScenarioError


class ControllerLoadError(ScenarioError):
    """A controller reference that cannot be loaded, or a class that is not a controller."""


def split_ref(ref: str) -> tuple[str, str]:
    """'pkg.mod:Class' -> ('pkg.mod', 'Class'); 'dir/file.py:Class' -> ('dir/file.py', 'Class')."""
    if not isinstance(ref, str):
        raise ControllerLoadError(f"controller {ref!r}: want MODULE:CLASS or FILE.py:CLASS")
    where, sep, name = ref.rpartition(":")
    if not sep or not where or not name or not all(part.isidentifier() for part in name.split(".")):
        raise ControllerLoadError(f"controller {ref!r}: want MODULE:CLASS (e.g. mypkg.control:MyController) "
                                  "or FILE.py:CLASS")
    return where, name


def _is_file_ref(where: str) -> bool:
    return where.endswith(".py") or os.sep in where or "/" in where


def canonical_ref(ref: str, base_dir: Path | None = None) -> str:
    """The reference with a file's path made absolute (relative to base_dir, or the current
    directory), so that it names the same class from anywhere."""
    where, name = split_ref(ref)
    if _is_file_ref(where):
        path = Path(where)
        if not path.is_absolute():
            path = (base_dir or Path.cwd()) / path
        return f"{path.resolve()}:{name}"
    return ref


def _module_from_file(path: Path, ref: str):
    if not path.is_file():
        raise ControllerLoadError(f"controller {ref!r}: no such file {path}")
    digest = hashlib.sha256(str(path).encode()).hexdigest()[:12]
    name = f"formation_controller_{path.stem}_{digest}"
    if name in sys.modules:
        return sys.modules[name]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise ControllerLoadError(f"controller {ref!r}: {path} is not a Python file")
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # before running it, as import does (dataclasses, pickling look it up)
    try:
        spec.loader.exec_module(module)
    except Exception as exc:
        del sys.modules[name]
        raise ControllerLoadError(f"controller {ref!r}: importing {path} raised {type(exc).__name__}: {exc}") from exc
    return module


def load_class(ref: str, base_dir: Path | None = None) -> tuple[str, type]:
    """(canonical reference, the class), checked against the controller interface."""
    ref = canonical_ref(ref, base_dir)
    where, name = split_ref(ref)
    if _is_file_ref(where):
        module = _module_from_file(Path(where), ref)
    else:
        if "" not in sys.path and os.getcwd() not in sys.path:  # `python -m` and the console script differ
            sys.path.insert(0, os.getcwd())
        try:
            module = importlib.import_module(where)
        except ModuleNotFoundError as exc:
            raise ControllerLoadError(f"controller {ref!r}: no module named {exc.name!r} (searched the current "
                                      "directory and sys.path; a file works as FILE.py:CLASS)") from None
        except Exception as exc:
            raise ControllerLoadError(f"controller {ref!r}: importing {where} raised {type(exc).__name__}: {exc}") \
                from exc
    obj = module
    for part in name.split("."):
        if not hasattr(obj, part):
            raise ControllerLoadError(f"controller {ref!r}: {where} has no {part!r}")
        obj = getattr(obj, part)
    problems = check_controller_class(obj, ref)
    if problems:
        raise ControllerLoadError(f"controller {ref!r} is not a controller (agents/controller.py): "
                                  + "; ".join(problems))
    return ref, obj


def _check_params(params, where: str) -> dict:
    if not isinstance(params, dict):
        raise ControllerLoadError(f"{where} must be a table of values, got {params!r}")
    for key, value in params.items():
        if isinstance(value, float) and not math.isfinite(value):
            raise ControllerLoadError(f"{where}.{key} must be finite, got {value}")
    return dict(params)


def load_entry(ref: str, params: dict | None = None, base_dir: Path | None = None) -> ControllerEntry:
    canonical, cls = load_class(ref, base_dir)
    return ControllerEntry(canonical, cls, _check_params(params or {}, "controller params"))


def parse_param(text: str) -> tuple[str, object]:
    """'kp=4' -> ('kp', 4.0); 'mode=fast' -> ('mode', 'fast'); 'on=true' -> ('on', True)."""
    key, sep, value = str(text).partition("=")
    key = key.strip()
    if not sep or not key.isidentifier():
        raise ControllerLoadError(f"bad --controller-param {text!r}: want KEY=VALUE")
    value = value.strip()
    if value in ("true", "false"):
        return key, value == "true"
    try:
        number = float(value)
    except ValueError:
        return key, value
    if not math.isfinite(number):
        raise ControllerLoadError(f"bad --controller-param {text!r}: the value must be finite")
    return key, number


def parse_controller_table(raw, base_dir: Path | None, n_followers: int) -> ControllerChoice:
    """A scenario's [controller] table: ``class`` and ``params`` for every follower, and
    ``[[controller.vehicles]]`` (``label``, ``class``, ``params``) for some."""
    if not isinstance(raw, dict):
        raise ControllerLoadError(f"controller must be a table, got {raw!r}")
    unknown = sorted(set(raw) - {"class", "params", "vehicles"})
    if unknown:
        raise ControllerLoadError(f"unknown key(s) {', '.join('controller.' + k for k in unknown)}")
    default = None
    if "class" in raw:
        default = load_entry(raw["class"], _check_params(raw.get("params", {}), "controller.params"), base_dir)
    elif "params" in raw:
        raise ControllerLoadError("controller.params needs controller.class")
    per_vehicle = {}
    vehicles = raw.get("vehicles", [])
    if not isinstance(vehicles, list):
        raise ControllerLoadError("controller.vehicles must be an array of tables ([[controller.vehicles]])")
    for i, item in enumerate(vehicles):
        where = f"controller.vehicles[{i}]"
        if not isinstance(item, dict) or "label" not in item or "class" not in item:
            raise ControllerLoadError(f"{where} must be a table with label and class")
        unknown = sorted(set(item) - {"label", "class", "params"})
        if unknown:
            raise ControllerLoadError(f"unknown key(s) {', '.join(where + '.' + k for k in unknown)}")
        label = item["label"]
        if isinstance(label, bool) or not isinstance(label, int) or not 1 <= label <= n_followers:
            raise ControllerLoadError(f"{where}.label must be a follower's label 1..{n_followers} (the leader is the "
                                      f"trajectory, or the paper's leader law), got {label!r}")
        if label in per_vehicle:
            raise ControllerLoadError(f"{where}.label {label} has an entry already")
        per_vehicle[label] = load_entry(item["class"], _check_params(item.get("params", {}), f"{where}.params"),
                                        base_dir)
    return ControllerChoice(default, per_vehicle)


def controller_table(choice: ControllerChoice) -> dict:
    """The [controller] table of a choice (what parse_controller_table reads back)."""
    out: dict = {}
    if choice.default is not None:
        out["class"] = choice.default.ref
        if choice.default.params:
            out["params"] = dict(choice.default.params)
    if choice.per_vehicle:
        out["vehicles"] = [{"label": label, "class": e.ref, **({"params": dict(e.params)} if e.params else {})}
                           for label, e in sorted(choice.per_vehicle.items())]
    return out


def child_python_path(choice: ControllerChoice) -> list[str]:
    """The directories a child process needs on sys.path to import the choice's modules as this
    process did (a file reference needs none)."""
    roots = []
    entries = ([choice.default] if choice.default else []) + list(choice.per_vehicle.values())
    for entry in entries:
        where, _ = split_ref(entry.ref)
        if _is_file_ref(where):
            continue
        top = sys.modules.get(where.split(".")[0])
        file = getattr(top, "__file__", None)
        if file:
            path = Path(file).resolve()
            root = path.parent.parent if path.name == "__init__.py" else path.parent
        else:  # a namespace package
            locations = list(getattr(top, "__path__", []))
            if not locations:
                continue
            root = Path(locations[0]).resolve().parent
        if str(root) not in roots:
            roots.append(str(root))
    return roots
