"""bridge/swarm/run_lock.py: one launcher per run directory."""
from __future__ import annotations

import signal
import subprocess
import sys

import pytest

from bridge.swarm.run_lock import LOCK_NAME, RunDirInUse, RunDirLock


def test_a_second_lock_on_a_run_directory_is_refused_naming_the_holder_until_it_is_released(tmp_path):
    out = tmp_path / "run"
    first = RunDirLock(out)
    with pytest.raises(RunDirInUse, match=rf"{out} is in use by another formation run \(launcher PID \d+\)"):
        RunDirLock(out)
    first.release()
    second = RunDirLock(out)
    assert second.held
    second.release()


def test_a_killed_holder_leaves_no_lock_behind(tmp_path):
    out = tmp_path / "run"
    holder = subprocess.Popen([sys.executable, "-c", "import sys, time; from pathlib import Path; "
                               "from bridge.swarm.run_lock import RunDirLock; lock = RunDirLock(Path(sys.argv[1])); "
                               "print('held', flush=True); time.sleep(60)", str(out)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RunDirInUse, match=f"launcher PID {holder.pid}"):
            RunDirLock(out)
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=10)
        lock = RunDirLock(out)  # the file is still there; the kernel dropped the lock with its holder
        assert (out / LOCK_NAME).exists() and lock.held
        lock.release()
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait()


def test_a_refused_run_removes_the_directory_it_made(tmp_path):
    out = tmp_path / "new"
    RunDirLock(out).discard()
    assert not out.exists()
    kept = tmp_path / "kept"
    kept.mkdir()
    RunDirLock(kept).discard()
    assert kept.is_dir()  # not made by the lock: left where it was
