"""The compiled kernels' cache directory (agents/jit.py): named after every source it depends on."""
from __future__ import annotations


def test_the_cache_directory_follows_every_kernel_source(tmp_path):
    """numba checks a cached kernel only against its own file; the outer step inlines the laws
    of four other files. A kernel's cache directory is named after every source of agents/ and
    of its own package: changing any one gives a new directory, so a stale kernel is never
    loaded. Decorating a kernel leaves numba's global setting as it was."""
    import numba

    from agents import jit
    from agents.follower_kernel import outer_step_kernel
    from sim.inner_kernel import advance_kernel

    laws, pkg = tmp_path / "laws", tmp_path / "pkg"
    laws.mkdir(), pkg.mkdir()
    for d, name in ((laws, "observer.py"), (laws, "follower.py"), (pkg, "inner_loop.py")):
        (d / name).write_text(f"# {name}\n")
    before = jit.source_hash(laws, pkg)
    assert jit.source_hash(pkg, laws) == before  # order does not matter
    (laws / "observer.py").write_text("# observer.py, one law changed\n")
    jit.source_hash.cache_clear()
    assert jit.source_hash(laws, pkg) != before
    (pkg / "inner_loop.py").write_text("# the inner loop changed\n")
    assert jit.source_hash(laws, pkg) not in (before, jit.source_hash.__wrapped__(laws, tmp_path / "none"))
    # The kernels' caches: agents/ alone for the laws; agents/ and sim/ for the inner loop.
    outer_dir, inner_dir = jit.cache_dir(outer_step_kernel.py_func), jit.cache_dir(advance_kernel.py_func)
    assert outer_dir != inner_dir and outer_dir.parent == inner_dir.parent == jit.cache_root()
    assert str(outer_step_kernel._cache._cache_path).startswith(str(outer_dir))
    assert str(advance_kernel._cache._cache_path).startswith(str(inner_dir))
    assert numba.config.CACHE_DIR != str(outer_dir)  # numba's own setting is untouched
