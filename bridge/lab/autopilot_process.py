"""One real `formation autopilot` process on free ports, and a pymavlink client for it: started
as the launcher starts one (`python -m bridge.cli.autopilot ...`, READY line with its ports on
stdout), stopped by its PID. For tests and benchmarks of the autopilot node."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass

from pymavlink import mavutil

READY_TIMEOUT_S = 20.0  # how long a starting autopilot may take to print READY
STOP_TIMEOUT_S = 10.0  # how long a stopped autopilot may take to exit after SIGTERM
IDLE_PERIOD_S = 0.02  # how often wait_msg calls on_idle while it waits


@dataclass
class AutopilotProc:
    proc: subprocess.Popen
    ports: dict
    log_dir: str

    @property
    def sysid(self) -> int:
        return int(self.ports["sysid"])

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        return self.proc.returncode


def start_autopilot(log_dir: str, *extra: str, vehicle: int = 1, scenario: str = "paper") -> AutopilotProc:
    cmd = [sys.executable, "-m", "bridge.cli.autopilot", "--scenario", scenario, "--vehicle", str(vehicle),
           "--port-base", "0", "--log-dir", log_dir, *extra]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=open(os.path.join(log_dir, "stderr.txt"), "w"),
                            text=True)
    deadline = time.monotonic() + READY_TIMEOUT_S
    line = ""
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith("READY") or proc.poll() is not None:
            break
    if not line.startswith("READY"):
        proc.kill()
        proc.wait()
        raise RuntimeError(f"autopilot did not start: {line!r}; stderr: "
                           f"{open(os.path.join(log_dir, 'stderr.txt')).read()}")
    ports = dict(kv.split("=", 1) for kv in line.split()[1:])
    return AutopilotProc(proc, ports, log_dir)


def connect(port: int, source_system: int = 255, source_component: int = 190):
    """A pymavlink client listening where the autopilot sends (it answers whoever talks)."""
    return mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=source_system,
                                      source_component=source_component, dialect="common")


def wait_msg(conn, mtype, cond=lambda m: True, timeout=5.0, on_idle=None):
    """The first message of a type (or types) satisfying cond, or None after timeout.

    on_idle() is called every IDLE_PERIOD_S of waiting (e.g. to keep a setpoint stream going)."""
    types = {mtype} if isinstance(mtype, str) else set(mtype)
    deadline = time.monotonic() + timeout
    next_idle = time.monotonic()
    while time.monotonic() < deadline:
        if on_idle is not None and time.monotonic() >= next_idle:
            on_idle()
            next_idle = time.monotonic() + IDLE_PERIOD_S
        m = conn.recv_match(blocking=True, timeout=0.01)
        if m is not None and m.get_type() in types and cond(m):
            return m
    return None


def command(conn, target, cmd, *params, timeout=3.0, on_idle=None):
    p = list(params) + [0.0] * (7 - len(params))
    conn.mav.command_long_send(target, 1, cmd, 0, *p)
    return wait_msg(conn, "COMMAND_ACK", lambda m: m.command == cmd, timeout, on_idle)
