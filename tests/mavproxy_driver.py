"""MAVProxy as the integration tests drive it: through its stdin (its --cmd runs before the link
is up), on a GCS port, its console read line by line."""
from __future__ import annotations

import os
import queue
import subprocess
import sys
import threading
import time


def _reader(stream, q):
    for line in iter(stream.readline, ""):
        q.put(line)
    q.put(None)


class MavProxy:
    """MAVProxy driven through its stdin (its --cmd runs before the link is up), on a GCS port."""

    def __init__(self, port: int, tmp_path, *options: str) -> None:
        """options: more of MAVProxy's command-line options (e.g. --target-system 1)."""
        mp_exe = os.path.join(os.path.dirname(sys.executable), "mavproxy.py")
        self.proc = subprocess.Popen([sys.executable, mp_exe, f"--master=udpin:127.0.0.1:{port}",
                                      f"--state-basedir={tmp_path}", "--logfile", str(tmp_path / "mavproxy.tlog"),
                                      *options],
                                     cwd=tmp_path, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True)
        self.lines: queue.Queue = queue.Queue()
        threading.Thread(target=_reader, args=(self.proc.stdout, self.lines), daemon=True).start()
        self.seen: list[str] = []

    def wait_for(self, text, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=0.1)
            except queue.Empty:
                continue
            if line is None:
                break
            self.seen.append(line)
            if text in line:
                return line
        return None

    def send(self, cmd):
        self.proc.stdin.write(cmd + "\n")
        self.proc.stdin.flush()

    def close(self):
        try:
            if self.proc.poll() is None:
                self.send("exit")
                self.proc.stdin.close()
                self.proc.wait(timeout=15)
        except (OSError, subprocess.TimeoutExpired):
            pass
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait(timeout=5)
