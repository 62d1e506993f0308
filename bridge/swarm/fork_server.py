"""The swarm's fork server: one process imports what every agent and autopilot runs and loads
the compiled kernels once; each child is a fork of it, not a new interpreter.

Why: a new interpreter spends seconds of CPU on its imports and kernels and keeps much memory of
its own (docs/results/process-start.md); a fork shares it with the server page by page until it
writes to one (the server freezes its heap first, so the garbage collector leaves it alone). What the child runs is what a new
interpreter would run: ``bridge.cli.main(argv)``, its descriptors 0-2 the launcher's pipes and
log file, the signals as in a new interpreter, its title (``ps``, /proc/PID/cmdline) the command
line it would have had.

Protocol: a Unix SEQPACKET socket pair between the launcher (``ForkServer``) and the server
(``serve``); every packet is one JSON object.
- server -> launcher, once: ``{"ready": true, "pid": N}`` after the imports and the kernels;
- launcher -> server: ``{"argv": [...], "title": "...", "seq": K}`` with three descriptors
  attached (the child's stdin, stdout and stderr); server -> launcher: ``{"pid": N, "seq": K}``
  or ``{"error": "...", "seq": K}``;
- server -> launcher, when a child ends: ``{"exit": N, "code": C}``, C as Popen's returncode
  (negative: the signal that ended it).
The server stops when the launcher's end closes. Each child has PR_SET_PDEATHSIG on the
server, which has it on the launcher: nothing outlives a launcher that is killed.

The scenario whose kernels the server loads comes pickled on its stdin (the launcher's
checked Scenario). A kernel that fails to load is not fatal: each child then loads its own.
"""
from __future__ import annotations

import ctypes
import io
import json
import os
import pickle
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

SPAWN_MODES = ("fork", "exec")  # how the launcher starts its children (formation run --spawn)
PR_SET_PDEATHSIG = 1
PACKET_BYTES = 1 << 16  # a request: argv and title, a few kB at most
# The server's own arguments end with this much room: a child's title is written over the
# server's argv (and environment) area, and a child's command line is longer than the server's.
TITLE_ROOM = 4096
REPLY_TIMEOUT_S = 30.0  # a fork takes milliseconds; a server this slow to answer is hung


def die_with_parent() -> None:
    """PR_SET_PDEATHSIG: SIGTERM when the parent ends. Runs in a child between fork and exec
    (or here, after fork). The signal comes when the *thread* that started the child ends, not
    the process: a thread that starts children must live as long as they should."""
    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
    except OSError:
        pass


class ForkServerError(RuntimeError):
    """The fork server did not start or stopped answering; the message says why."""


# ---------------------------------------------------------------------------------------------
# The launcher's side

class ForkedProcess:
    """A child of the fork server, as the launcher holds it: the part of ``subprocess.Popen``
    the launcher uses (pid, stdin, stdout, returncode, poll, wait)."""

    def __init__(self, server: "ForkServer", pid: int, stdin, stdout) -> None:
        self._server = server
        self.pid = pid
        self.stdin = stdin
        self.stdout = stdout
        self.returncode: int | None = None

    def poll(self) -> int | None:
        if self.returncode is None:
            self.returncode = self._server.exit_code(self.pid)
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        deadline = None if timeout is None else time.monotonic() + timeout
        while self.poll() is None:
            left = None if deadline is None else deadline - time.monotonic()
            if left is not None and left <= 0:
                raise subprocess.TimeoutExpired(f"pid {self.pid}", timeout)
            self._server.wait_exit(self.pid, 0.2 if left is None else min(left, 0.2))
        return self.returncode


class ForkServer:
    """Starts ``python -m bridge.swarm.fork_server`` and forks the swarm's children from it."""

    def __init__(self, python: str, scenario, stderr_path, env: dict | None = None,
                 ready_timeout_s: float = 90.0) -> None:
        try:
            pickled = pickle.dumps(scenario)
        except (pickle.PicklingError, TypeError, AttributeError) as exc:
            raise ForkServerError(f"the scenario cannot go to the fork server ({exc})") from None
        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        self._sock = ours
        self._replies: queue.Queue = queue.Queue()
        self._codes: dict[int, int] = {}
        self._cond = threading.Condition()
        self._lock = threading.Lock()  # one request at a time (restarts come from another thread)
        self._closed = False
        self._seq = 0
        self._python = python
        with open(stderr_path, "w") as err:
            self.proc = subprocess.Popen(
                [python, "-m", "bridge.cli.fork_server", "--socket-fd", str(theirs.fileno()), "--room", "." * TITLE_ROOM],
                stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=err, pass_fds=[theirs.fileno()],
                preexec_fn=die_with_parent, cwd=os.getcwd(), env=env)
        theirs.close()
        self._stderr_path = stderr_path
        try:
            self.proc.stdin.write(pickled)
            self.proc.stdin.close()
        except OSError:
            pass  # it died at start: the wait below says so
        threading.Thread(target=self._read, name="fork-server", daemon=True).start()
        try:
            reply = self._replies.get(timeout=ready_timeout_s)
        except queue.Empty:
            self.close()
            raise ForkServerError(f"the fork server did not start within {ready_timeout_s:g} s{self._tail()}") from None
        if not reply.get("ready"):
            self.close()
            raise ForkServerError(f"the fork server did not start{self._tail()}")
        self.pid = self.proc.pid

    def _tail(self) -> str:
        try:
            text = "\n".join(Path(self._stderr_path).read_text().splitlines()[-8:])
        except OSError:
            return ""
        return f":\n{text}" if text else ""

    def _read(self) -> None:
        while True:
            try:
                data = self._sock.recv(PACKET_BYTES)
            except OSError:
                data = b""
            if not data:
                break
            try:
                msg = json.loads(data)
            except ValueError:
                print(f"formation run: a garbled packet from the fork server dropped: {data[:80]!r}", file=sys.stderr)
                continue
            if "exit" in msg:
                with self._cond:
                    self._codes[int(msg["exit"])] = int(msg["code"])
                    self._cond.notify_all()
            else:
                self._replies.put(msg)
        with self._cond:
            self._closed = True
            self._cond.notify_all()
        self._replies.put({"error": f"the fork server ended{self._tail()}"})

    def spawn(self, argv: list[str], stderr) -> ForkedProcess:
        """Fork a child that runs ``bridge.cli.main(argv)``, titled as ``python -m bridge.cli
        ARGV`` would be; ``stderr``: its log file (open)."""
        title = " ".join([self._python, "-m", "bridge.cli", *argv])
        in_r, in_w = os.pipe()
        out_r, out_w = os.pipe()
        try:
            with self._lock:
                self._seq += 1
                packet = json.dumps({"argv": list(argv), "title": title, "seq": self._seq}).encode()
                try:
                    socket.send_fds(self._sock, [packet], [in_r, out_w, stderr.fileno()])
                except OSError as exc:
                    raise ForkServerError(f"the fork server is gone ({exc}){self._tail()}") from None
                reply = self._reply(self._seq)
        finally:
            os.close(in_r)
            os.close(out_w)
        if "pid" not in reply:
            os.close(in_w)
            os.close(out_r)
            raise ForkServerError(reply.get("error", "the fork server refused"))
        # As Popen(text=True, bufsize=1) makes them: lines go out at once; lines come in as they come.
        stdin = io.TextIOWrapper(io.open(in_w, "wb", -1), write_through=True, line_buffering=True)
        stdout = io.TextIOWrapper(io.open(out_r, "rb", -1))
        return ForkedProcess(self, int(reply["pid"]), stdin, stdout)

    def _reply(self, seq: int) -> dict:
        """The answer to request ``seq`` (an answer to an earlier one, come after its time, is dropped)."""
        deadline = time.monotonic() + REPLY_TIMEOUT_S
        while True:
            try:
                reply = self._replies.get(timeout=max(deadline - time.monotonic(), 0.0))
            except queue.Empty:
                return {"error": f"the fork server did not answer within {REPLY_TIMEOUT_S:g} s{self._tail()}"}
            if reply.get("seq", seq) == seq:
                return reply

    def exit_code(self, pid: int) -> int | None:
        with self._cond:
            code = self._codes.get(pid)
            if code is None and self._closed and not _alive(pid):
                code = self._codes[pid] = -signal.SIGTERM  # the server went first: PR_SET_PDEATHSIG ended it
            return code

    def wait_exit(self, pid: int, timeout_s: float) -> None:
        with self._cond:
            if pid not in self._codes and not self._closed:
                self._cond.wait(timeout_s)
        if self._closed:
            time.sleep(min(timeout_s, 0.05))

    def close(self, timeout_s: float = 5.0) -> None:
        """Let the server end (after its children, which the launcher stops first)."""
        try:
            self._sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self._sock.close()
        try:
            self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _alive(pid: int) -> bool:
    """Whether process ``pid`` exists and is not a zombie (it is not this process's child)."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().rsplit(b")", 1)[1].split()[0] != b"Z"
    except (OSError, IndexError):
        return False
