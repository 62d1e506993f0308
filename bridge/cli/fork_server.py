"""The fork server's own side: the process ``python -m bridge.cli.fork_server`` that the launcher's
ForkServer (bridge/swarm/fork_server.py, which says the protocol) starts. It imports what every
agent and autopilot runs, loads the compiled kernels once, then forks a child per request that
runs ``bridge.cli.main(argv)``: the same program as a new ``python -m bridge.cli`` interpreter.
It sits with the command line because each child *is* a `formation` command."""
from __future__ import annotations

import argparse
import atexit
import io
import json
import os
import pickle
import select
import signal
import socket
import sys
import traceback
import warnings

from bridge.swarm.fork_server import PACKET_BYTES, die_with_parent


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
