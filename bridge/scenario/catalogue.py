"""The built-in scenarios: the TOML files of ``bridge/scenario/builtin/``, package data of
``bridge``, known by their names (``paper`` is ``builtin/paper.toml``)."""
from __future__ import annotations

from importlib import resources
from importlib.abc import Traversable

BUILTIN_PACKAGE = "bridge.scenario"  # the package whose data holds them
BUILTIN_FOLDER = "builtin"  # their folder inside it
SUFFIX = ".toml"


def builtin_folder() -> Traversable:
    """The folder of the built-in scenario files (inside the installed package)."""
    return resources.files(BUILTIN_PACKAGE).joinpath(BUILTIN_FOLDER)


def builtin_names() -> list[str]:
    """The built-in scenarios' names, sorted."""
    return sorted(p.name[:-len(SUFFIX)] for p in builtin_folder().iterdir() if p.name.endswith(SUFFIX))


def builtin_text(name: str) -> str | None:
    """The TOML text of the built-in scenario ``name``, or None if there is none of that name."""
    res = builtin_folder().joinpath(f"{name}{SUFFIX}")
    return res.read_text() if res.is_file() else None
