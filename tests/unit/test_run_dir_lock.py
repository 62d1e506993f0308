"""bridge/swarm/run_lock.py in one process: one launcher per run directory."""
from __future__ import annotations

import pytest

from bridge.swarm.run_lock import RunDirInUse, RunDirLock


def test_a_second_lock_on_a_run_directory_is_refused_naming_the_holder_until_it_is_released(tmp_path):
    out = tmp_path / "run"
    first = RunDirLock(out)
    with pytest.raises(RunDirInUse, match=rf"{out} is in use by another formation run \(launcher PID \d+\)"):
        RunDirLock(out)
    first.release()
    second = RunDirLock(out)
    assert second.held
    second.release()


def test_a_refused_run_removes_the_directory_it_made(tmp_path):
    out = tmp_path / "new"
    RunDirLock(out).discard()
    assert not out.exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    RunDirLock(kept).discard()
    assert kept.is_dir()  # not made by the lock: left where it was
