"""A swarm across hosts: what the router costs, and what unsynchronised clocks do.

    python benchmarks/bench_multihost.py [--repeats 2] [--lockstep-duration 4] [--realtime-duration 12]
                                          [--offsets-ms 0,2,10,50,200] [--skip-router-cost] [--skip-clock]
                                          [--json FILE]

1. Time per step through the router against peer mode: `paper` in lockstep on this machine
   (127.0.0.1), with the agents in a peer mesh, through a plain TCP router, and through a router
   with TLS, user/password and the scenario's ACL plus MAVLink signing. Prints the stepping speed
   (sim s per wall s, from the agents' step clocks) and the wall time per outer step, medians.
2. Clock offset between hosts (needs root: network namespaces, bridge/lab/netns.py): the router in
   one namespace, the leader and follower 1 in a second, followers 2 and 3 in a third, through the
   secured router. The third host's agents run with `--clock-offset` (their wall clock shifted, as
   an unsynchronised host's is), both hosts started with one shared `--epoch`. For each offset,
   a real-time run (`--max-clock-skew 0`: the refusal off, to see the effect) prints the formation
   settling time (worst follower and axis), the largest final formation error, the largest
   distance from the reference simulator, and the largest neighbour-estimate age used; then a
   real-time run with the default bound (whether the swarm refuses), and a lockstep run with the
   largest offset (lockstep needs no clock sync: same deviation from the reference as at 0).
Timings depend on the machine's load: on a shared machine, quote them as measured under load.
--json FILE also writes both tables, with the command, date, commit and machine
(benchmarks/results_data.py; docs/results/security-and-faults.md renders it).
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bridge.lab.netns import NetnsLab
from bridge.runs.run_dir import step_timings
from results_data import Provenance

REPO = Path(__file__).resolve().parent.parent

PY = [sys.executable, "-m", "bridge.cli"]


def _secrets(d: Path, router_host: str) -> tuple[Path, Path]:
    subprocess.run(PY + ["certs", str(d / "tls"), "--host", router_host], check=True, capture_output=True, cwd=REPO)
    auth = d / "auth.txt"
    auth.write_text("".join(f"agent{k}:{os.urandom(12).hex()}\n" for k in range(4)))
    auth.chmod(0o600)
    return d / "tls", auth


def _router(argv_prefix: list[str], listen: str, tls: Path | None, auth: Path | None, err: Path, start=None):
    argv = PY + ["router", "--listen", listen]
    if tls is not None:
        argv += ["--tls-dir", str(tls), "--auth", str(auth), "--acl", "paper"]
    popen = dict(stdout=subprocess.PIPE, stderr=open(err, "w"), text=True, cwd=REPO)
    proc = start(argv, **popen) if start else subprocess.Popen(argv, **popen)
    line = proc.stdout.readline()
    if not line.startswith("READY"):
        raise RuntimeError(f"router did not start: {err.read_text()[-2000:]}")
    return proc


def _stop(proc) -> None:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


ROUTER_COLUMNS = ["bus", "x real time", "ms per step", "runs, x real time"]
CLOCK_COLUMNS = ["offset ms", "formation settles s", "final error m", "from reference m", "max neighbour age ms",
                 "refused"]


def router_cost(repeats: int, duration: float) -> dict:
    """Part 1; its results table."""
    rows = []
    print(f"1. lockstep `paper`, {duration:g} s of sim time, this machine (127.0.0.1), medians of {repeats}")
    print(f"   {'bus':<46} {'x real time':>11} {'ms per step':>12}   runs")
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        tls, auth = _secrets(d, "127.0.0.1")
        from bridge.swarm.ports import free_tcp_ports
        plain_port, tls_port = free_tcp_ports(2)
        plain = _router([], f"tcp/127.0.0.1:{plain_port}", None, None, d / "plain.err")
        secured = _router([], f"tls/127.0.0.1:{tls_port}", tls, auth, d / "secured.err")
        try:
            cases = [("peer mesh (no router)", []),
                     ("router, tcp", ["--zenoh-router", f"tcp/127.0.0.1:{plain_port}"]),
                     ("router, TLS + user/password + ACL, signed MAVLink",
                      ["--zenoh-router", f"tls/127.0.0.1:{tls_port}", "--zenoh-tls-ca", str(tls / "ca.pem"),
                       "--zenoh-auth", str(auth), "--signing"])]
            dt = 1.0 / 250.0
            base = None
            for name, extra in cases:
                rates = []
                for i in range(repeats):
                    out = d / f"run-{len(rates)}-{abs(hash(name))}"
                    proc = subprocess.run(PY + ["run", "paper", "--lockstep", "--duration", str(duration),
                                                "--port-base", "0", "--no-gcs", "--out", str(out), "--json", *extra],
                                          capture_output=True, text=True, timeout=900, cwd=REPO)
                    if proc.returncode != 0:
                        raise RuntimeError(f"{name}: {proc.stderr[-2000:]}")
                    rates.append(json.loads(proc.stdout)["stepping_x_real_time"])
                rate = statistics.median(rates)
                ms = dt / rate * 1e3
                base = base or ms
                print(f"   {name:<46} {rate:>11.2f} {ms:>12.3f}   {', '.join(f'{r:.2f}' for r in rates)}"
                      + ("" if ms == base else f"   ({ms / base:.2f}x peer mode)"))
                rows.append([name, rate, ms, ", ".join(f"{r:.2f}" for r in rates)])
        finally:
            _stop(plain)
            _stop(secured)
    return {"name": "router-cost", "title": f"lockstep `paper`, {duration:g} s of sim time, medians of {repeats}",
            "columns": ROUTER_COLUMNS, "rows": rows, "formats": {"x real time": ".2f", "ms per step": ".2f"}}


def _neighbour_age_max(run_dirs: list[Path]) -> float:
    ages = [float(np.max(t["neighbour_age_s"])) for t in step_timings(*run_dirs)
            if t.size and "neighbour_age_s" in t.dtype.names]
    return max(ages) if ages else float("nan")


def _split_run(lab, tmp: Path, tls: Path, auth: Path, mode: str, duration: float, offset_s: float,
               skew_args: list[str], tag: str) -> tuple[dict | None, str]:
    endpoint = f"tls/{lab.addr['router']}:7447"
    epoch = time.time() + 15.0  # both hosts' t = 0 (their launchers start together)
    procs = {}
    for host, vehicles, off in (("hostA", "0,1", 0.0), ("hostB", "2,3", offset_s)):
        argv = PY + ["run", "paper", f"--{mode}", "--duration", str(duration), "--no-gcs", "--vehicles", vehicles,
                     "--zenoh-router", endpoint, "--zenoh-tls-ca", str(tls / "ca.pem"), "--zenoh-auth", str(auth),
                     "--signing", "--out", str(tmp / f"{tag}-{host}"), *skew_args]
        if mode == "realtime":
            argv += ["--epoch", repr(epoch), "--clock-offset", repr(off)]
        procs[host] = lab.start(host, argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=REPO)
    errors = []
    for host, proc in procs.items():
        _, err = proc.communicate(timeout=600)
        if proc.returncode != 0:  # the first agent's own words, from its log
            said = [l.split(": ", 1)[-1] for f in sorted((tmp / f"{tag}-{host}").glob("agent*.stderr"))
                    for l in f.read_text().splitlines() if l.startswith("formation agent")]
            errors.append(f"{host}: " + (said[0] if said else err.strip().splitlines()[-1] if err.strip() else "?"))
    dirs = [tmp / f"{tag}-hostA", tmp / f"{tag}-hostB"]
    rep = subprocess.run(PY + ["report", *map(str, dirs), "--json"], capture_output=True, text=True, timeout=300,
                         cwd=REPO)
    summary = json.loads(rep.stdout) if rep.returncode == 0 else None
    if summary is not None:
        summary["max_neighbour_age_s"] = _neighbour_age_max(dirs)
    return summary, "; ".join(errors)


def clock_offsets(offsets_ms: list[float], duration: float) -> dict | None:
    """Part 2; its results table (None: no network namespaces here)."""
    why = NetnsLab.unavailable()
    if why:
        print(f"2. clock offset across hosts: skipped ({why})")
        return None
    rows, refusals, lockstep = [], {}, None
    print(f"2. real time across 3 network namespaces through the secured router, `paper`, {duration:g} s; "
          "followers 2 and 3's host clock shifted by the offset")
    print(f"   {'offset ms':>9} {'formation settles s':>19} {'final error m':>13} {'from reference m':>16} "
          f"{'max nbr age ms':>14}  refused?")
    with tempfile.TemporaryDirectory() as tmp, NetnsLab(["router", "hostA", "hostB"]) as lab:
        tmp = Path(tmp)
        tls, auth = _secrets(tmp, lab.addr["router"])
        router = _router([], f"tls/{lab.addr['router']}:7447", tls, auth, tmp / "router.err",
                         start=lambda argv, **kw: lab.start("router", argv, **kw))
        try:
            for off in offsets_ms:
                s, err = _split_run(lab, tmp, tls, auth, "realtime", duration, off / 1e3, ["--max-clock-skew", "0"],
                                    f"rt{off:g}")
                if s is None or None in s["final_position_error_m"].values():
                    print(f"   {off:>9g} failed: {err or 'a vehicle left no record'}")
                    rows.append([off, None, None, None, None, f"failed: {err or 'a vehicle left no record'}"])
                    continue
                settle = [t for v in s["formation_settling_s"].values() for t in v[:3]]
                worst = "never" if any(t is None for t in settle) else f"{max(settle):.2f}"
                print(f"   {off:>9g} {worst:>19} {max(s['final_position_error_m'].values()):>13.2e} "
                      f"{s['max_deviation_from_reference_m']:>16.3f} {s['max_neighbour_age_s'] * 1e3:>14.1f}  "
                      f"no (bound off){'; ' + err if err else ''}")
                rows.append([off, None if worst == "never" else max(settle), max(s["final_position_error_m"].values()),
                             s["max_deviation_from_reference_m"], s["max_neighbour_age_s"] * 1e3,
                             "no (bound off)" + ("; " + err if err else "")])
            for off in (offsets_ms[1] if len(offsets_ms) > 1 else 0.0, max(offsets_ms)):
                _, err = _split_run(lab, tmp, tls, auth, "realtime", 2.0, off / 1e3, [], f"bound{off:g}")
                print(f"   {off:>9g} with the default bound: {'refused: ' + err if err else 'ran'}")
                refusals[f"{off:g}"] = f"refused: {err}" if err else "ran"
            s, err = _split_run(lab, tmp, tls, auth, "lockstep", 4.0, max(offsets_ms) / 1e3, [], "ls")
            print(f"   lockstep with hosts {max(offsets_ms):g} ms apart (the offset is not even applied: lockstep reads "
                  f"no clock): from reference {s['max_deviation_from_reference_m']:.2e} m" if s else f"   lockstep: {err}")
            lockstep = s["max_deviation_from_reference_m"] if s else None
        finally:
            _stop(router)
    note = "; ".join(f"{off} ms with the default bound: {what}" for off, what in refusals.items())
    if lockstep is not None:
        note += f"; lockstep with hosts {max(offsets_ms):g} ms apart: {lockstep:.2e} m from the reference"
    return {"name": "clock-offset", "title": f"real time across 3 network namespaces through the secured router, "
                                             f"`paper`, {duration:g} s", "columns": CLOCK_COLUMNS, "rows": rows,
            "null": "never", "note": note,
            "formats": {"formation settles s": ".2f", "final error m": ".2g", "from reference m": ".3f",
                        "max neighbour age ms": ".1f"}}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--lockstep-duration", type=float, default=4.0)
    ap.add_argument("--realtime-duration", type=float, default=12.0)
    ap.add_argument("--offsets-ms", default="0,2,10,50,200")
    ap.add_argument("--skip-router-cost", action="store_true")
    ap.add_argument("--skip-clock", action="store_true")
    ap.add_argument("--json", metavar="FILE", help="also write the tables to FILE (JSON, for docs/results/)")
    a = ap.parse_args()
    prov = Provenance()
    tables = []
    if not a.skip_router_cost:
        tables.append(router_cost(a.repeats, a.lockstep_duration))
    if not a.skip_clock:
        clock = clock_offsets([float(x) for x in a.offsets_ms.split(",")], a.realtime_duration)
        if clock is not None:
            tables.append(clock)
    if a.json:
        prov.write(a.json, tables)


if __name__ == "__main__":
    main()
