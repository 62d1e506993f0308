"""A small lab of network namespaces, for tests and benchmarks that need several hosts on one machine.

``NetnsLab(["router", "hostA", "hostB"])`` makes one namespace per host (names made unique with
this process's id), a bridge in the first one and a veth link from every other host to it,
with private test addresses of its own (10.211.0.1/24 for the first host, .2, .3, ... for the
others) and each namespace's loopback up; nothing is routed out of the namespaces. ``start``
runs a command inside a host (``ip netns exec``, which becomes the command: its PID is the
command's), ``close`` stops every process it started (SIGTERM, then SIGKILL, by PID), then any
other process still in its namespaces, and deletes the namespaces (and so their links).
Use it in a ``with`` block: it tears down whatever happens. Needs root; ``NetnsLab.unavailable()``
says why it cannot be made here, or None.
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time

SUBNET = "10.211.0"


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    out = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30)
    if check and out.returncode != 0:
        raise RuntimeError(f"ip {' '.join(args)}: {out.stderr.strip()}")
    return out


class NetnsLab:
    def __init__(self, hosts: list[str]) -> None:
        self.hosts = list(hosts)
        tag = f"f11-{os.getpid()}"
        self.ns = {h: f"{tag}-{h}" for h in hosts}
        self.addr = {h: f"{SUBNET}.{i + 1}" for i, h in enumerate(hosts)}
        self.procs: list[subprocess.Popen] = []
        self._made: list[str] = []

    @staticmethod
    def unavailable() -> str | None:
        """Why namespaces cannot be made here (None: they can)."""
        if os.geteuid() != 0:
            return "needs root to make network namespaces (ip netns); CI runs as root"
        if shutil.which("ip") is None:
            return "the ip command (iproute2) is not installed"
        probe = f"f11-probe-{os.getpid()}"
        out = _ip("netns", "add", probe, check=False)
        if out.returncode != 0:
            return f"cannot make a network namespace: {out.stderr.strip()}"
        _ip("netns", "del", probe, check=False)
        return None

    def __enter__(self) -> "NetnsLab":
        try:
            self._build()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _build(self) -> None:
        hub = self.hosts[0]
        for h in self.hosts:
            _ip("netns", "add", self.ns[h])
            self._made.append(self.ns[h])
            _ip("-n", self.ns[h], "link", "set", "lo", "up")
        _ip("-n", self.ns[hub], "link", "add", "br0", "type", "bridge")
        _ip("-n", self.ns[hub], "addr", "add", f"{self.addr[hub]}/24", "dev", "br0")
        _ip("-n", self.ns[hub], "link", "set", "br0", "up")
        for i, h in enumerate(self.hosts[1:], 1):
            _ip("-n", self.ns[hub], "link", "add", f"to{i}", "type", "veth", "peer", "name", "eth0",
                "netns", self.ns[h])
            _ip("-n", self.ns[hub], "link", "set", f"to{i}", "master", "br0")
            _ip("-n", self.ns[hub], "link", "set", f"to{i}", "up")
            _ip("-n", self.ns[h], "addr", "add", f"{self.addr[h]}/24", "dev", "eth0")
            _ip("-n", self.ns[h], "link", "set", "eth0", "up")

    def start(self, host: str, argv: list[str], **popen) -> subprocess.Popen:
        proc = subprocess.Popen(["ip", "netns", "exec", self.ns[host], *argv], **popen)
        self.procs.append(proc)
        return proc

    def run(self, host: str, argv: list[str], timeout: float = 30) -> subprocess.CompletedProcess:
        return subprocess.run(["ip", "netns", "exec", self.ns[host], *argv], capture_output=True, text=True,
                              timeout=timeout)

    def pids_inside(self) -> list[int]:
        pids = []
        for ns in self._made:
            out = _ip("netns", "pids", ns, check=False)
            pids += [int(p) for p in out.stdout.split()]
        return pids

    def close(self, grace_s: float = 10.0) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                try:
                    os.kill(proc.pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
        deadline = time.monotonic() + grace_s
        for proc in self.procs:
            try:
                proc.wait(timeout=max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait()
        for pid in self.pids_inside():  # anything our processes left in the namespaces
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        for ns in reversed(self._made):
            _ip("netns", "del", ns, check=False)
        self._made = []
