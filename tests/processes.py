"""Process checks the integration tests share: every PID a test starts must be gone afterwards,
and waiting for what a process says."""
from __future__ import annotations

import os
import time

POLL_S = 0.05


def alive(pid: int) -> bool:
    """Whether ``pid`` is a running process (a zombie is not a process left behind)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split(")")[-1].split()[0] != "Z"
    except OSError:
        return False


def until(cond, timeout: float = 3.0) -> bool:
    """Whether ``cond()`` became true within ``timeout`` seconds (polled every POLL_S): a client's
    telemetry follows a command by up to one heartbeat."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(POLL_S)
    return False
