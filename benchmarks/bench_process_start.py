"""Start time and resident memory of each process kind of the swarm.

    python benchmarks/bench_process_start.py [--repeat 5]

For `formation autopilot` (one vehicle of `paper`, lockstep, free ports) and `formation agent`
(follower 1, against that autopilot, its Zenoh session on a free port), once READY: the wall
time from exec to the READY line, and the memory: RSS (resident, shared library pages
included), PSS (resident, each shared page divided among the processes that map it: what a
swarm of many processes really adds up to) and USS (private to the process). An agent's READY
waits for its autopilot's first heartbeat (1 Hz), so its own set-up (imports, scenario,
compiled kernels, Zenoh session) is measured apart: an agent whose autopilot does not answer
gives up after --autopilot-timeout 0.1 s, and exec-to-exit minus that is its set-up. Medians
over --repeat runs; the compiled kernels are warmed first (one round whose figures are
dropped), as `formation run` does. Each kind is measured twice: as a new interpreter
(`formation run --spawn exec`) and as a fork of the fork server (bridge/swarm/fork_server.py, the
default `--spawn fork`; the server's own start, once per run, is printed apart). A fork's PSS
and USS are what it adds while the server holds the shared pages.
"""
from __future__ import annotations

import argparse
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bridge.swarm.fork_server import ForkServer
from bridge.scenario.reader import load_scenario


def _memory_kb(pid: int) -> tuple[int, int, int]:
    """(RSS, PSS, USS) in kB, from /proc/PID/smaps_rollup."""
    fields = {}
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()[1:]:
        name, value = line.split(":", 1)
        fields[name] = int(value.split()[0])
    return fields["Rss"], fields["Pss"], fields["Private_Clean"] + fields["Private_Dirty"]


def _free_tcp() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


def _launch(argv: list[str], server: ForkServer | None):
    if server is None:
        return subprocess.Popen([sys.executable, "-m", "bridge.cli", *argv], stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    with open(os.devnull, "w") as err:
        return server.spawn(argv, err)


def _start(argv: list[str], server: ForkServer | None) -> tuple[object, float, str]:
    t0 = time.monotonic()
    proc = _launch(argv, server)
    for line in proc.stdout:
        if line.startswith("READY"):
            return proc, time.monotonic() - t0, line
    raise SystemExit(f"{argv[0]} exited before READY (code {proc.wait()})")


def _stop(proc) -> None:
    if proc.poll() is None:
        os.kill(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait()


def _agent_setup_s(server: ForkServer | None) -> float:
    """An agent against a port nobody serves: exec to exit, minus its 0.1 s wait for a heartbeat."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    proc = _launch(["agent", "--scenario", "paper", "--vehicle", "1", "--lockstep", "--mavlink-port", str(port),
                    "--zenoh-listen", f"tcp/127.0.0.1:{_free_tcp()}", "--autopilot-timeout", "0.1"], server)
    proc.stdout.read()
    proc.wait()
    return time.monotonic() - t0 - 0.1


def one_round(server: ForkServer | None = None) -> dict[str, tuple[float, ...]]:
    ap, ap_s, line = _start(["autopilot", "--scenario", "paper", "--vehicle", "1", "--lockstep", "--port-base", "0",
                             "--gcs", "off"], server)
    try:
        fields = dict(f.split("=", 1) for f in line.split()[1:] if "=" in f)
        ap_mem = _memory_kb(ap.pid)
        ag, ag_s, _ = _start(["agent", "--scenario", "paper", "--vehicle", "1", "--lockstep", "--mavlink-port",
                              fields["offboard_port"], "--zenoh-listen", f"tcp/127.0.0.1:{_free_tcp()}", "--go-stdin"],
                             server)
        try:
            ag_mem = _memory_kb(ag.pid)
        finally:
            _stop(ag)
    finally:
        _stop(ap)
    return {"autopilot": (ap_s, *ap_mem), "agent": (ag_s, *ag_mem), "agent set-up": (_agent_setup_s(server), 0, 0, 0)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    t0 = time.monotonic()
    subprocess.run([sys.executable, "-c", "pass"], check=True)
    floor = time.monotonic() - t0
    one_round()  # warm the kernel cache and the page cache
    rounds = [one_round() for _ in range(args.repeat)]
    servers, forked = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(args.repeat):
            t0 = time.monotonic()
            server = ForkServer(sys.executable, load_scenario("paper"), Path(tmp) / "server.stderr")
            servers.append((time.monotonic() - t0, *_memory_kb(server.pid)))
            try:
                forked.append(one_round(server))
            finally:
                server.close()
    print(f"python -c pass: {1e3 * floor:.0f} ms; medians of {args.repeat}")
    print(f"{'process':20} {'start ms':>9} {'RSS MB':>8} {'PSS MB':>8} {'USS MB':>8}")
    for how, rows in (("", rounds), (" (fork)", forked)):
        for kind in ("autopilot", "agent", "agent set-up"):
            start, rss, pss, uss = (statistics.median(r[kind][i] for r in rows) for i in range(4))
            mem = f"{rss / 1024:8.1f} {pss / 1024:8.1f} {uss / 1024:8.1f}" if rss else f"{'':8} {'':8} {'':8}"
            print(f"{kind + how:20} {1e3 * start:9.0f} {mem}")
    start, rss, pss, uss = (statistics.median(r[i] for r in servers) for i in range(4))
    print(f"{'fork server':20} {1e3 * start:9.0f} {rss / 1024:8.1f} {pss / 1024:8.1f} {uss / 1024:8.1f}")
    print("(agent: exec to READY, which waits for the autopilot's first 1 Hz heartbeat; "
          "agent set-up: the agent's own start, without that wait)")


if __name__ == "__main__":
    main()
