"""bridge/swarm/run_lock.py: one launcher per run directory."""
from __future__ import annotations

import signal
import subprocess
import sys

import pytest

from bridge.swarm.run_lock import LOCK_NAME, RunDirInUse, RunDirLock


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
