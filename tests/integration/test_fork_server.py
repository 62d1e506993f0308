"""The fork server (bridge/swarm/fork_server.py): each child is a fork that runs `python -m bridge.cli
ARGV` as a new interpreter would (its pipes, exit code, signals, title), and nothing outlives
the server or the launcher. Real processes, real autopilots on free UDP ports."""
from __future__ import annotations

import json
import os
import signal
import sys
import time
from pathlib import Path

import pytest

from bridge.swarm.fork_server import ForkServer
from bridge.scenario.reader import load_scenario
from tests.processes import alive

AUTOPILOT = ["autopilot", "--scenario", "paper", "--vehicle", "1", "--lockstep", "--port-base", "0", "--gcs", "off"]


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    fs = ForkServer(sys.executable, load_scenario("paper"), tmp_path_factory.mktemp("fork") / "server.stderr")
    yield fs
    fs.close()
    assert fs.proc.returncode is not None


def _spawn(fs: ForkServer, tmp_path: Path, argv: list[str]):
    with open(tmp_path / "child.stderr", "w") as err:
        return fs.spawn(argv, err)


def _ready_line(proc) -> str:
    for line in proc.stdout:
        if line.startswith("READY"):
            return line
    pytest.fail(f"no READY line; exit code {proc.wait(10)}")


def test_a_fork_runs_the_command_with_its_pipes_exit_code_and_title(server, tmp_path):
    listing = _spawn(server, tmp_path, ["scenarios"])
    assert listing.pid != server.pid and listing.wait(30) == 0
    assert "paper" in listing.stdout.read()  # its stdout is the launcher's pipe

    refused = _spawn(server, tmp_path, ["scenario", "show", "no-such-scenario"])
    assert refused.wait(30) == 2
    assert "no-such-scenario" in (tmp_path / "child.stderr").read_text()  # its stderr is the log file given

    ap = _spawn(server, tmp_path, AUTOPILOT)
    try:
        assert "mode=lockstep" in _ready_line(ap)
        title = Path(f"/proc/{ap.pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        assert "-m bridge.cli autopilot --scenario paper --vehicle 1" in title  # what ps shows
        assert Path(f"/proc/{ap.pid}/comm").read_text().strip() == Path(sys.executable).name[:15]  # pgrep, top
        assert ap.poll() is None
        os.kill(ap.pid, signal.SIGTERM)  # the autopilot's own handler: a clean stop
        assert ap.wait(15) == 0
    finally:
        if ap.poll() is None:
            os.kill(ap.pid, signal.SIGKILL)
    killed = _spawn(server, tmp_path, AUTOPILOT)
    _ready_line(killed)
    os.kill(killed.pid, signal.SIGKILL)
    assert killed.wait(15) == -signal.SIGKILL  # as Popen reports a signal


def test_a_garbled_request_is_refused_and_the_server_goes_on(server, tmp_path):
    with server._lock:  # a request without descriptors, then one that is not JSON
        for packet in (json.dumps({"argv": ["scenarios"], "title": "x"}).encode(), b"\xff not json"):
            server._sock.send(packet)
            reply = server._replies.get(timeout=10)
            assert "bad request" in reply["error"]
    assert _spawn(server, tmp_path, ["scenarios"]).wait(30) == 0


def test_a_killed_server_takes_its_children_with_it(tmp_path):
    fs = ForkServer(sys.executable, load_scenario("paper"), tmp_path / "server.stderr")
    try:
        ap = _spawn(fs, tmp_path, AUTOPILOT)
        _ready_line(ap)
        os.kill(fs.pid, signal.SIGKILL)
        deadline = time.monotonic() + 15
        while alive(ap.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not alive(ap.pid)  # PR_SET_PDEATHSIG on the server
        assert ap.wait(5) == -signal.SIGTERM  # the server cannot say: the launcher's handle knows it ended
    finally:
        fs.close()


def test_forked_and_new_interpreter_swarms_fly_the_same_lockstep_run(tmp_path):
    """Lockstep is deterministic: a swarm of forks and a swarm of new interpreters log the same
    numbers, bit for bit, in every agent's series and every vehicle's truth."""
    import subprocess
    runs = {}
    for spawn in ("fork", "exec"):
        out = tmp_path / spawn
        proc = subprocess.run([sys.executable, "-m", "bridge.cli", "run", "paper", "--lockstep", "--duration", "1",
                               "--port-base", "0", "--no-gcs", "--out", str(out), "--spawn", spawn, "--json"],
                              capture_output=True, text=True, timeout=240)
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert ("fork_server_pid" in json.loads((out / "run.json").read_text())) == (spawn == "fork")
        runs[spawn] = out
    names = sorted(p.name for p in runs["fork"].glob("*.csv") if "timing" not in p.name)
    assert len(names) == 2 * 4 + 3  # agent<k>.csv and agent<k>_trust.csv of 4 agents, vehicle<k>_truth.csv of 3
    for name in names:
        assert (runs["fork"] / name).read_text() == (runs["exec"] / name).read_text(), name
