"""agents/jit.py: a kernel's cache directory is named after every source file of agents/ and of
the top-level package that defines the kernel, subpackages included, so that a change to any of
them, or a move, never loads a stale compiled kernel."""
from __future__ import annotations

import numba

from agents import jit


def _package(root, files):
    for rel, text in files.items():
        f = root / rel
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_text(text)


def _key(*dirs):
    return jit.source_hash.__wrapped__(*dirs)  # uncached: the files change between calls


def test_a_change_to_any_source_file_of_the_package_changes_the_key(tmp_path):
    laws, pkg = tmp_path / "laws", tmp_path / "pkg"
    files = {"__init__.py": "", "inner_loop.py": "# inner\n", "sub/__init__.py": "", "sub/deep/__init__.py": "",
             "sub/deep/kernels.py": "# kernels\n", "sub/helper.py": "# helper\n"}
    _package(laws, {"__init__.py": "", "observer.py": "# observer\n"})
    _package(pkg, files)
    before = _key(laws, pkg)
    assert _key(pkg, laws) == before  # order does not matter
    seen = {before}
    for rel in files:
        (pkg / rel).write_text(files[rel] + "# changed\n")
        key = _key(laws, pkg)
        assert key not in seen, rel
        seen.add(key)
        (pkg / rel).write_text(files[rel])
        assert _key(laws, pkg) == before, rel
    (laws / "observer.py").write_text("# observer, one law changed\n")
    assert _key(laws, pkg) not in seen


def test_a_file_moved_between_folders_changes_the_key(tmp_path):
    pkg = tmp_path / "pkg"
    _package(pkg, {"__init__.py": "", "a/__init__.py": "", "b/__init__.py": "", "a/kernels.py": "# k\n"})
    before = _key(pkg)
    (pkg / "a" / "kernels.py").rename(pkg / "b" / "kernels.py")
    assert _key(pkg) != before
    (pkg / "b" / "kernels.py").unlink()
    assert _key(pkg) != before  # a file gone counts too


def test_the_package_root_is_the_top_level_package(tmp_path):
    _package(tmp_path / "pkg", {"__init__.py": "", "sub/__init__.py": "", "sub/deep/__init__.py": "",
                                "sub/deep/kernels.py": ""})
    assert jit.package_root(tmp_path / "pkg" / "sub" / "deep" / "kernels.py") == (tmp_path / "pkg").resolve()
    (tmp_path / "loose.py").write_text("")
    assert jit.package_root(tmp_path / "loose.py") == tmp_path.resolve()


def test_the_kernels_caches_follow_agents_and_their_own_package():
    from agents.follower_kernel import outer_step_kernel
    from sim.inner_kernel import advance_kernel

    outer_dir, inner_dir = jit.cache_dir(outer_step_kernel.py_func), jit.cache_dir(advance_kernel.py_func)
    assert outer_dir.name == jit.source_hash(jit.package_root(jit._LAWS / "observer.py"))
    assert outer_dir != inner_dir and outer_dir.parent == inner_dir.parent == jit.cache_root()
    assert str(outer_step_kernel._cache._cache_path).startswith(str(outer_dir))
    assert str(advance_kernel._cache._cache_path).startswith(str(inner_dir))
    assert numba.config.CACHE_DIR != str(outer_dir)  # numba's own setting is untouched
