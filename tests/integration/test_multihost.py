"""One swarm, three hosts: network namespaces joined by veth links to a bridge, with
private test addresses of their own (bridge/lab/netns.py). The router (TLS, user/password, ACL
from the scenario) runs in one; the leader and follower 1 in another, followers 2 and 3 in the
third, each host started with `formation run --vehicles`, MAVLink signing on, the second host
seconds after the first host's swarm is up and waiting for it. The lockstep run must reproduce
the reference simulator; every process and namespace goes, whatever happens.
Skips, saying why, where namespaces cannot be made (not root)."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from bridge.lab.netns import NetnsLab
from processes import alive

REPO = Path(__file__).resolve().parents[2]
PY = [sys.executable, "-m", "bridge.cli"]
LATE_HOST_S = 3.0  # how long after the first host's swarm is up the second host's launcher starts


def _read_until(stream, text: str, timeout_s: float) -> str:
    """The lines of ``stream`` up to and including the first that holds ``text`` (read by a
    thread that stops there, so the rest is left to ``communicate``)."""
    lines: list[str] = []
    found = threading.Event()

    def read() -> None:
        for line in iter(stream.readline, ""):
            lines.append(line)
            if text in line:
                found.set()
                return

    threading.Thread(target=read, daemon=True).start()
    assert found.wait(timeout_s), f"no {text!r} within {timeout_s} s: {''.join(lines)[-3000:]}"
    return "".join(lines)


@pytest.fixture
def lab():
    why = NetnsLab.unavailable()
    if why:
        pytest.skip(why)
    with NetnsLab(["router", "hostA", "hostB"]) as lab:
        yield lab
    assert not lab.pids_inside()


def test_a_lockstep_swarm_split_over_three_hosts_through_a_secured_router_reproduces_the_reference(lab, tmp_path):
    router_ip = lab.addr["router"]
    certs = subprocess.run(PY + ["certs", str(tmp_path / "tls"), "--host", router_ip], capture_output=True,
                           text=True, timeout=60, cwd=REPO)
    assert certs.returncode == 0, certs.stderr
    auth = tmp_path / "auth.txt"
    auth.write_text("".join(f"agent{k}:{os.urandom(12).hex()}\n" for k in range(4)))
    auth.chmod(0o600)
    endpoint = f"tls/{router_ip}:7447"
    router = lab.start("router", PY + ["router", "--listen", endpoint, "--tls-dir", str(tmp_path / "tls"),
                                       "--auth", str(auth), "--acl", "paper"],
                       stdout=subprocess.PIPE, stderr=open(tmp_path / "router.stderr", "w"), text=True, cwd=REPO)
    ready = router.stdout.readline()
    assert ready.startswith("READY") and "tls=on auth=on acl=on" in ready, (tmp_path / "router.stderr").read_text()
    # the router is reached over the lab's own link: hostB's route to it is its veth
    route = lab.run("hostB", ["ip", "route", "get", router_ip])
    assert route.returncode == 0 and "dev eth0" in route.stdout, route
    runs, early_err = {}, {}
    for host, vehicles in (("hostA", "0,1"), ("hostB", "2,3")):
        out = tmp_path / host
        runs[host] = (out, lab.start(host, PY + [
            "run", "paper", "--lockstep", "--duration", "4", "--no-gcs", "--vehicles", vehicles,
            "--zenoh-router", endpoint, "--zenoh-tls-ca", str(tmp_path / "tls" / "ca.pem"),
            "--zenoh-auth", str(auth), "--signing", "--out", str(out)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO))
        if host == "hostA":  # hosts never start together: B's launcher starts after A's swarm is up and waiting
            early_err[host] = _read_until(runs[host][1].stderr, "swarm up", timeout_s=120)
            time.sleep(LATE_HOST_S)
    for host, (out, proc) in runs.items():
        _, err = proc.communicate(timeout=180)
        err = early_err.get(host, "") + err
        assert proc.returncode == 0, f"{host}: {err[-3000:]}"
        assert "formation report" in err  # it says how to merge the hosts' directories
    a, b = runs["hostA"][0], runs["hostB"][0]
    assert {p.name for p in a.glob("agent?.csv")} == {"agent0.csv", "agent1.csv"}
    assert {p.name for p in b.glob("agent?.csv")} == {"agent2.csv", "agent3.csv"}
    for d, labels in ((a, [1]), (b, [2, 3])):
        for k in labels:  # each vehicle's own key, private, in its host's run directory
            assert (d / "keys" / f"vehicle{k}.key").stat().st_mode & 0o777 == 0o600
        assert json.loads((d / "run.json").read_text())["signing"] == labels
    report = subprocess.run(PY + ["report", str(a), str(b), "--json"], capture_output=True, text=True, timeout=120,
                            cwd=REPO)
    assert report.returncode == 0, report.stderr
    summary = json.loads(report.stdout)
    assert summary["exit"] == "completed" and summary["sim_s"] == pytest.approx(4.0)
    assert [set(m) for m in summary["machines"]] == [{"cores", "busy_pct", "idle_pct", "steal_pct"}] * 2  # each host's
    assert summary["max_deviation_from_reference_m"] < 1e-3
    pids = [p for d in (a, b) for p in json.loads((d / "run.json").read_text())["pids"]]
    assert len(pids) == 7 and not [p for p in pids if alive(p)]
    # and the traffic went where it should: through the router, signed on every vehicle's link
    for d, k in ((a, 1), (b, 2), (b, 3)):
        log = (d / f"vehicle{k}.log").read_text()
        assert "accepted setpoints" in log and "unsigned" not in log
    print(f"\nMULTIHOST lockstep through the router: max deviation from the reference "
          f"{summary['max_deviation_from_reference_m']:.2e} m, stepping {summary['stepping_x_real_time']:.2f}x real time")
