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

import argparse
import atexit
import ctypes
import io
import json
import os
import pickle
import queue
import select
import signal
import socket
import subprocess
import sys
import threading
import time
import traceback
import warnings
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
                [python, "-m", "bridge.swarm.fork_server", "--socket-fd", str(theirs.fileno()), "--room", "." * TITLE_ROOM],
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


# ---------------------------------------------------------------------------------------------
# The server's side

def preload(scenario) -> None:
    """What every child would import and load: the agent's and the autopilot's commands and the
    kernels of ``scenario`` (the paper's cores too: the autopilots load theirs)."""
    import bridge.cli  # noqa: F401
    import bridge.cli.agent  # noqa: F401
    import bridge.cli.autopilot  # noqa: F401
    from sim.reference import load_swarm_kernels
    try:
        load_swarm_kernels(scenario)
    except Exception as exc:  # noqa: BLE001 - each child then loads (and reports) its own
        print(f"formation fork server: kernels not preloaded ({type(exc).__name__}: {exc}); "
              "each child loads its own", file=sys.stderr, flush=True)


def _send(sock: socket.socket, msg: dict) -> None:
    try:
        sock.send(json.dumps(msg).encode())
    except OSError:
        pass  # the launcher is gone; the loop ends on its next read


def serve(sock: socket.socket) -> None:
    """Fork a child for each request until the launcher's end closes; report each child's end."""
    pidfds: dict[int, int] = {}  # pidfd -> pid
    os.close(os.pidfd_open(os.getpid()))  # Linux 5.3 or later: else this fails before READY (the launcher execs instead)
    _send(sock, {"ready": True, "pid": os.getpid()})
    while True:
        ready, _, _ = select.select([sock, *pidfds], [], [])
        for fd in ready:
            if fd in pidfds:
                pid = pidfds.pop(fd)
                os.close(fd)
                _, status = os.waitpid(pid, 0)
                _send(sock, {"exit": pid, "code": os.waitstatus_to_exitcode(status)})
                continue
            try:
                data, fds, _, _ = socket.recv_fds(sock, PACKET_BYTES, 3)
            except OSError:
                data, fds = b"", []
            if not data:
                return
            request = {}
            try:
                request = json.loads(data)
                if len(fds) != 3:
                    raise ValueError(f"a request carries 3 descriptors, this one {len(fds)}")
                argv, title = [str(a) for a in request["argv"]], str(request["title"])
            except (ValueError, KeyError, TypeError) as exc:
                for f in fds:
                    os.close(f)
                seq = request.get("seq") if isinstance(request, dict) else None
                _send(sock, {"error": f"bad request: {exc}", "seq": seq})
                continue
            sys.stdout.flush()
            sys.stderr.flush()
            try:
                pid = os.fork()
            except OSError as exc:  # out of processes or memory: the launcher names the child it wanted
                pid = None
                _send(sock, {"error": f"fork failed: {exc}", "seq": request.get("seq")})
            if pid == 0:
                _child(argv, title, fds, sock, list(pidfds))
            for f in fds:
                os.close(f)
            if pid is not None:
                pidfds[os.pidfd_open(pid)] = pid
                _send(sock, {"pid": pid, "seq": request.get("seq")})


def _child(argv: list[str], title: str, fds: list[int], sock: socket.socket, pidfds: list[int]) -> None:
    """In the fork: become ``python -m bridge.cli ARGV`` and never return."""
    code = 1
    try:
        sock.close()  # this process's copies of the server's descriptors
        for fd in pidfds:
            os.close(fd)
        die_with_parent()
        for target, fd in enumerate(fds):
            os.dup2(fd, target)
        for fd in fds:
            if fd > 2:
                os.close(fd)
        # A new reader on descriptor 0 (the server's own stdin was read to its end).
        sys.stdin = io.open(0, "r", closefd=False, encoding=sys.stdin.encoding, errors=sys.stdin.errors)
        signal.signal(signal.SIGINT, signal.default_int_handler)  # as a new interpreter has them
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        set_title(title)
        from bridge import cli
        sys.argv = [cli.__file__, *argv]
        code = cli.main(argv)
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        if not isinstance(exc.code, int) and exc.code is not None:
            print(exc.code, file=sys.stderr)
    except KeyboardInterrupt:
        _flush()
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        os.kill(os.getpid(), signal.SIGINT)  # ends by the signal, as a new interpreter does
    except BaseException:  # noqa: BLE001 - whatever happens, the fork ends here
        traceback.print_exc()
        code = 1
    _flush()
    os._exit(int(code or 0) & 0xFF)


def set_title(title: str) -> None:
    """What ``ps`` shows (/proc/PID/cmdline); the thread keeps the interpreter's name ("python":
    pgrep, top), which setproctitle would rename after the title's start."""
    try:
        import setproctitle
        with open("/proc/self/comm") as f:
            comm = f.read().strip()
        setproctitle.setproctitle(title)
        setproctitle.setthreadtitle(comm)
    except (ImportError, OSError):
        pass


def _flush() -> None:
    try:
        atexit._run_exitfuncs()  # logging.shutdown and the like, as at a normal exit
    except BaseException:  # noqa: BLE001
        pass
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):
            pass


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bridge.swarm.fork_server")
    p.add_argument("--socket-fd", type=int, required=True)
    p.add_argument("--room", default="", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    sock = socket.socket(fileno=args.socket_fd)
    die_with_parent()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the launcher's to handle: it stops the children
    warnings.filterwarnings("ignore", message=".*use of fork.*", category=DeprecationWarning)
    set_title(f"{os.path.basename(sys.executable)} -m bridge.swarm.fork_server")
    scenario = pickle.loads(sys.stdin.buffer.read())
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.close(devnull)
    preload(scenario)
    from bridge.nodes.heap import freeze_startup_heap
    freeze_startup_heap()
    serve(sock)
    return 0


if __name__ == "__main__":
    sys.exit(main())
