"""One run directory, one launcher.

A second `formation run` given the --out of a run still going would clear that run's files
(bridge/swarm/launcher.py ``clear_earlier_run``), write its own between them, and then report on the
mixture. So the launcher holds an advisory lock (flock) on ``DIR/.formation.lock`` from its
plan to its report; a second launcher is refused before it writes anything, with the first
one's PID. The kernel drops the lock when its holder ends, however it ends: a SIGKILLed launcher
leaves the file behind but no lock on it.
"""
from __future__ import annotations

import fcntl
import os
from pathlib import Path

LOCK_NAME = ".formation.lock"


class RunDirInUse(RuntimeError):
    """Another launcher holds the run directory; the message names it."""


class RunDirLock:
    """The lock on one run directory (made if missing), held until ``release``."""

    def __init__(self, out: Path) -> None:
        self._fd: int | None = None
        self.made_dir = not out.is_dir()
        out.mkdir(parents=True, exist_ok=True)
        self.path = out / LOCK_NAME
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 32, 0).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            raise RunDirInUse(f"run directory {out} is in use by another formation run (launcher PID {holder}); "
                              "give each run its own --out") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode("ascii"), 0)
        self._fd = fd

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        """Let another run have the directory (idempotent)."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None

    def discard(self) -> None:
        """A run refused before it wrote anything: release, and remove the directory again if
        this lock made it and nothing else is in it."""
        self.release()
        if self.made_dir:
            try:
                self.path.unlink()
                self.path.parent.rmdir()
            except OSError:  # something else is in it (or went already): leave it
                pass

    def __del__(self) -> None:
        self.release()
