"""Where numba keeps the compiled kernels: one directory per version of their sources.

numba checks a cached kernel only against the file that defines it. The outer step
(agents/follower.py) calls the laws of observer.py, position.py, thrust_attitude.py and
finite_time.py and is cached with their code inside it: after one of those files changed
(an upgrade, an edit) the old step would be loaded, stale. So the cache lives in a directory
named after a hash of every source file of the packages that hold kernels (agents/, sim/):
any change to any of them starts a fresh cache. ``configure`` runs when agents/ is imported,
before any kernel is defined.

The base directory is $NUMBA_CACHE_DIR if set, else $XDG_CACHE_HOME (or ~/.cache), under
formation-sitl/numba/. Each version's kernels take about 2 MB.
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

PACKAGES = ("agents", "sim")  # every module that defines or is inlined into a compiled kernel


def source_hash(files) -> str:
    """A short hash of the files' names and contents."""
    h = hashlib.sha256()
    for f in sorted(Path(f) for f in files):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def kernel_sources() -> list[Path]:
    root = Path(__file__).resolve().parent.parent
    return [f for pkg in PACKAGES for f in (root / pkg).glob("*.py")]


def cache_dir() -> Path:
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "formation-sitl", "numba")
    return Path(base) / source_hash(kernel_sources())


def configure() -> None:
    """Point numba's cache at ``cache_dir()`` (numba falls back to its own places if that
    directory cannot be written)."""
    import numba
    numba.config.CACHE_DIR = str(cache_dir())
