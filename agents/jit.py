"""``kernel``: the one way this project compiles a function (numba ``njit``, cached on disk).

A kernel is compiled once per machine and version of the code, then loaded from numba's cache.
numba checks a cached kernel only against the file that defines it, but a kernel carries the
compiled code of every kernel it calls: the follower's outer step (agents/follower_kernel.py)
holds the laws of observer.py, position.py, thrust_attitude.py and finite_time.py. After one of
those changed, numba would load the old step, stale. So each kernel's cache lives in a
directory named after a hash of every source file of ``agents`` (the laws a kernel may call)
and of the top-level package that defines it, subpackages included, each by its path inside
the package: any change to any of them, or a file moved from one folder to another, compiles
afresh.

The base directory is $NUMBA_CACHE_DIR if set, else $XDG_CACHE_HOME (or ~/.cache), under
formation-sitl/numba/. numba reads the cache directory when a function is decorated, so
``kernel`` sets it for that one function and puts numba's setting back.

The kernels' main cost is the C library's pow (docs/results/engine.md). numba binds pow to the
address its own helper library sees, on glibc the compatibility symbol pow@GLIBC_2.2.5: a
wrapper that, on every call, calls the core and then checks the result to set errno, which
compiled code never reads. The first ``kernel`` binds pow to that core itself, __pow_finite
(``bind_pow``): the same function the wrapper calls, so each power is the same float, some 5%
sooner over a run. Where there is no such core (not glibc) numba's binding stays. That is the
one process-wide change; importing this module does nothing.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import hashlib
import inspect
import os
from functools import lru_cache
from pathlib import Path

import llvmlite.binding
import numba

_LAWS = Path(__file__).resolve().parent  # agents/: every kernel may call the laws defined here
HASH_CHARS = 16  # hex digits of the sha256 that name a cache directory


def package_root(source: Path) -> Path:
    """The folder of the top-level package a source file belongs to: the highest folder above it
    that holds an ``__init__.py`` with every folder between (the file's own folder if none)."""
    root = Path(source).resolve().parent
    while (root.parent / "__init__.py").is_file():
        root = root.parent
    return root


@lru_cache(maxsize=None)
def source_hash(*package_dirs: Path) -> str:
    """A short hash of the paths and contents of the Python sources below the directories (every
    subfolder), each path relative to its directory's parent: ``agents/observer.py``."""
    h = hashlib.sha256()
    files = {(f.relative_to(Path(d).parent).as_posix(), f) for d in package_dirs for f in Path(d).rglob("*.py")}
    for name, f in sorted(files):
        h.update(name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:HASH_CHARS]


def cache_root() -> Path:
    base = os.environ.get("NUMBA_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "formation-sitl", "numba")
    return Path(base)


def cache_dir(fn) -> Path:
    """Where the compiled kernel of the function ``fn`` is kept."""
    return cache_root() / source_hash(_LAWS, package_root(Path(inspect.getfile(fn))))


# numpy's error model: a float division by zero gives inf or nan (IEEE 754) instead of raising,
# so the compiled code carries no zero test before each division; the kernels never divide by
# zero where a result is used (each divisor is a step, a weight total or a norm checked first).
ERROR_MODEL = "numpy"


# glibc's pow core without its errno wrapper, and the symbol versions it is exported under
# (x86_64 from 2.15, aarch64 from 2.17).
POW_CORE = b"__pow_finite"
POW_CORE_VERSIONS = (b"GLIBC_2.15", b"GLIBC_2.17")


def pow_core_address() -> int | None:
    """The address of glibc's pow core (``POW_CORE``), or None where the C library has none."""
    try:
        dlvsym = ctypes.CDLL(None).dlvsym
        libm = ctypes.CDLL(ctypes.util.find_library("m") or "libm.so.6")
    except (OSError, AttributeError):  # not glibc
        return None
    dlvsym.restype = ctypes.c_void_p
    dlvsym.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_char_p]
    for version in POW_CORE_VERSIONS:
        address = dlvsym(libm._handle, POW_CORE, version)  # an ifunc: the implementation for this CPU
        if address:
            return address
    return None


@lru_cache(maxsize=None)
def bind_pow() -> bool:
    """Bind the pow of compiled code to glibc's core (the module docstring), once per process,
    before any kernel is compiled or loaded; False where there is none (numba's binding stays)."""
    address = pow_core_address()
    if address is None:
        return False
    from numba.core.registry import cpu_target
    cpu_target.target_context  # numba binds the C math functions when its CPU target starts: first
    llvmlite.binding.add_symbol("pow", address)
    return True


def kernel(fn):
    """``numba.njit(cache=True, error_model=ERROR_MODEL)`` with the cache in ``cache_dir(fn)``
    (numba falls back to its own places if that directory cannot be written), pow bound to the
    C library's core (``bind_pow``)."""
    bind_pow()
    saved = numba.config.CACHE_DIR
    numba.config.CACHE_DIR = str(cache_dir(fn))
    try:
        return numba.njit(cache=True, error_model=ERROR_MODEL)(fn)
    finally:
        numba.config.CACHE_DIR = saved
