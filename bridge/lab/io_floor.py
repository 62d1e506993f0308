"""The floor of a lockstep step: the swarm's processes and messages with no work between them.

``measure`` forks the processes of a lockstep run of a scenario (the virtual leader, one agent
and one autopilot per follower) and steps them through the lockstep exchange of `formation run
--lockstep` with nothing else: each agent waits for its graph neighbours' estimates of the
step before (a Zenoh ring channel per neighbour, read by the stepping thread, on the swarm's
keys, in a peer mesh on 127.0.0.1 as `bridge/bus/zenoh_bus.py` opens it), puts its own (an
estimate's payload, of the size and plan of the agent's first, express, reliable, blocking),
sends its autopilot a SET_ATTITUDE_TARGET-sized datagram and waits for the state reply (one
datagram of LOCAL_POSITION_NED and ATTITUDE_QUATERNION's size); the autopilot answers each
datagram; the leader publishes LEADER_AHEAD_STEPS ahead of the followers it feeds. No control
law, no plant, no parsing, no logs, no trust, no liveliness, no waker thread.

With ``codecs`` the same loop also packs and parses the real frames and payloads
(`bridge/mavlink/frames.py`, `bridge/bus/wire.py`): the floor of the swarm's I/O as our code
does it. With ``bus="udp"`` the estimates go as plain UDP datagrams, one to each subscriber,
instead of over Zenoh: what the bus costs of the floor. With ``paced_hz`` the leader and the
agents start step k at k periods by the wall clock, as in a real-time run, and each process
sleeps between its steps. `benchmarks/bench_io_floor.py` is its command line;
`benchmarks/bench_swarm.py` sets it beside the real swarm.
"""
from __future__ import annotations

import functools
import multiprocessing as mp
import os
import resource
import socket
import statistics
import struct
import time

import zenoh

from agents.messages import EstimateMessage
from bridge.mavlink import frames as mf
from bridge.nodes.virtual_leader import LEADER_AHEAD_STEPS
from bridge.nodes.agent_schedule import bus_neighbours
from bridge.bus.wire import decode_estimate, encode_estimate, publish_key
from bridge.runs.host_load import cpu_ticks, shares_pct
from bridge.scenario.reader import load_scenario
from bridge.bus.config import peer_mesh_configs
from bridge.swarm.ports import free_tcp_ports
from bridge.lab.samples import first_message

STEP = struct.Struct("<q")  # the step index, first in every MAVLink-sized datagram of this benchmark
LABELLED = struct.Struct("<Bq")  # label and step, first in every estimate-sized payload
SETPOINT_BYTES = 12 + 39  # a MAVLink 2 SET_ATTITUDE_TARGET frame (payload trimmed as sent)
STATE_BYTES = (12 + 28) + (12 + 32)  # LOCAL_POSITION_NED + ATTITUDE_QUATERNION frames, one datagram


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def padded(step: int, size: int) -> bytes:
    return STEP.pack(step) + bytes(size - STEP.size)


class Codecs:
    """The real frames and payloads (``--codecs``): what the swarm packs and parses per message.
    ``first``: the vehicle's first estimate (``bridge.lab.samples.first_message``), whose values and plan
    every later one of this benchmark carries."""

    def __init__(self, first: EstimateMessage) -> None:
        self.first = first
        self.seq = 0

    def estimate(self, k: int) -> bytes:
        m = self.first
        return encode_estimate(EstimateMessage.from_flat(m.label, k, k * 0.004, m.flat, plan=m.plan))

    def label_and_step(self, payload: bytes) -> tuple[int, int]:
        msg = decode_estimate(payload)
        return msg.label, msg.step

    def setpoint(self, k: int) -> bytes:
        self.seq = (self.seq + 1) & 0xFF
        payload = mf.set_attitude_target_payload(4 * k, 1, 1, 0b00000111, (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, 0.6)
        return mf.frame(82, payload, self.seq, 255, 190)

    def state(self, k: int) -> bytes:
        self.seq = (self.seq + 1) & 0xFF
        a = mf.frame(32, mf.local_position_ned_payload(4 * k, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0), self.seq, 1, 1)
        b = mf.frame(31, mf.attitude_quaternion_payload(4 * k, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), self.seq, 1, 1)
        return a + b

    def parse(self, datagram: bytes) -> list:
        return mf.parse_datagram(datagram)


class ZenohBus:
    """The estimate bus as the swarm's (bridge/bus/zenoh_bus.py): a ring channel per neighbour."""

    def __init__(self, label: int, neighbours: list[int], swarm: str, config) -> None:
        self.session = zenoh.open(config.to_zenoh_config())
        self.pub = self.session.declare_publisher(
            publish_key(swarm, label), congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE, express=True)
        self.subs = {j: self.session.declare_subscriber(publish_key(swarm, j), zenoh.handlers.RingChannel(256))
                     for j in neighbours}

    def put(self, payload: bytes) -> None:
        self.pub.put(payload)

    def drain(self) -> list[bytes]:
        out = []
        for sub in self.subs.values():
            while (s := sub.try_recv()) is not None:
                out.append(s.payload.to_bytes())
        return out

    def wait(self, j: int) -> bytes:
        return self.subs[j].recv().payload.to_bytes()

    def close(self) -> None:
        self.session.close()


class UdpBus:
    """``--bus udp``: each estimate sent as one datagram to each process that reads it."""

    def __init__(self, sock: socket.socket, readers: list[tuple]) -> None:
        self.sock, self.readers = sock, readers
        sock.setblocking(False)

    def put(self, payload: bytes) -> None:
        for addr in self.readers:
            self.sock.sendto(payload, addr)

    def drain(self) -> list[bytes]:
        out = []
        while True:
            try:
                out.append(self.sock.recv(2048))
            except BlockingIOError:
                return out

    def wait(self, j: int) -> bytes:
        self.sock.setblocking(True)
        try:
            return self.sock.recv(2048)
        finally:
            self.sock.setblocking(False)

    def close(self) -> None:
        self.sock.close()


def run_bus_process(first: EstimateMessage, neighbours: list[int], make_bus, steps: int, warmup: int, ahead: int,
                    udp: socket.socket | None, peer: tuple | None, codecs: bool, period_s: float | None, ready,
                    results) -> None:
    """One agent (udp, peer: its socket and its autopilot's address) or the leader (None);
    first: its first estimate (the size of its payloads); period_s: step k starts at k periods
    after the start (``--paced``), else at once."""
    label = first.label
    codec = Codecs(first) if codecs else None
    size = len(encode_estimate(first))
    bus = make_bus()
    newest = {j: -1 for j in neighbours}

    def estimate(k: int) -> bytes:
        return codec.estimate(k) if codec else LABELLED.pack(label, k) + bytes(size - LABELLED.size)

    def take(payload: bytes) -> None:
        j, k = codec.label_and_step(payload) if codec else LABELLED.unpack_from(payload)
        if newest.get(j, k) < k:
            newest[j] = k

    # Start-up: publish step 0 until every neighbour's step 0 is in, then wait for all at the barrier
    # (after it every link and subscription of the mesh is up both ways).
    while min(newest.values(), default=0) < 0:
        bus.put(estimate(0))
        for payload in bus.drain():
            take(payload)
        time.sleep(0.02)
    ready.wait()
    for _ in range(10):
        bus.put(estimate(0))
        time.sleep(0.02)
    ready.wait()
    start_s = time.monotonic() + 0.05
    t0 = c0 = None
    for k in range(1, steps + warmup + 1):
        if k == warmup + 1:
            t0, c0 = time.perf_counter(), cpu_s()
        if period_s is not None and (wait_s := start_s + k * period_s - time.monotonic()) > 0:
            time.sleep(wait_s)
        need = k - 1 - (ahead if udp is None else 0)  # the leader runs `ahead` steps in front
        for payload in bus.drain():
            take(payload)
        for j in neighbours:
            while newest[j] < need:
                take(bus.wait(j))
        bus.put(estimate(k))
        if udp is not None:
            udp.sendto(codec.setpoint(k) if codec else padded(k, SETPOINT_BYTES), peer)
            reply = udp.recv(2048)
            if codec:
                codec.parse(reply)
    wall, cpu = time.perf_counter() - t0, cpu_s() - c0
    results.put((label, "leader" if udp is None else "agent", wall, cpu))
    # Stay until every neighbour is through (it may still need this process's last steps).
    ready.wait()
    bus.close()


def run_autopilot(first: EstimateMessage, udp: socket.socket, steps: int, warmup: int, codecs: bool,
                  results) -> None:
    label = first.label
    codec = Codecs(first) if codecs else None
    t0 = c0 = None
    for k in range(1, steps + warmup + 1):
        if k == warmup + 1:
            t0, c0 = time.perf_counter(), cpu_s()
        data, addr = udp.recvfrom(2048)
        if codec:
            codec.parse(data)
            udp.sendto(codec.state(k), addr)
        else:
            udp.sendto(padded(k, STATE_BYTES), addr)
    results.put((label, "autopilot", time.perf_counter() - t0, cpu_s() - c0))


def measure(scenario_name: str, steps: int, warmup: int, codecs: bool, bus: str = "zenoh",
            paced_hz: float | None = None, outer_rate_hz: float | None = None) -> dict:
    """One floor run (the module docstring; the arguments are its options): its figures as
    ``--json`` prints them. outer_rate_hz: the rate x_real_time is reckoned at (default: the
    scenario's), as `formation run --outer-rate`."""
    scenario = load_scenario(scenario_name)
    if paced_hz is not None:
        paced_hz = paced_hz or scenario.outer_rate_hz
    period_s = 1.0 / paced_hz if paced_hz else None
    labels = list(scenario.labels)
    swarm = f"floor{os.getpid()}"
    configs = peer_mesh_configs(len(labels), swarm, ports=free_tcp_ports(len(labels)))
    ctx = mp.get_context("fork")
    ready = ctx.Barrier(len(labels))
    results = ctx.Queue()
    reads = {label: bus_neighbours(scenario, label, lockstep=True) for label in labels}
    bus_socks = {}
    if bus == "udp":
        for label in labels:
            bus_socks[label] = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            bus_socks[label].bind(("127.0.0.1", 0))
    procs = []
    for label, config in zip(labels, configs):
        neighbours, first = reads[label], first_message(scenario, label)
        if bus == "udp":
            readers = [bus_socks[r].getsockname() for r in labels if label in reads[r]]
            make_bus = functools.partial(UdpBus, bus_socks[label], readers)
        else:
            make_bus = functools.partial(ZenohBus, label, neighbours, swarm, config)
        if label == 0:
            procs.append(ctx.Process(target=run_bus_process, args=(first, neighbours, make_bus, steps, warmup,
                                                                   LEADER_AHEAD_STEPS, None, None, codecs, period_s,
                                                                   ready, results)))
            continue
        agent_udp, ap_udp = (socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2))
        agent_udp.bind(("127.0.0.1", 0))
        ap_udp.bind(("127.0.0.1", 0))
        procs.append(ctx.Process(target=run_autopilot, args=(first, ap_udp, steps, warmup, codecs, results)))
        procs.append(ctx.Process(target=run_bus_process, args=(first, neighbours, make_bus, steps, warmup, 0,
                                                               agent_udp, ap_udp.getsockname(), codecs, period_s,
                                                               ready, results)))
    before = cpu_ticks()
    for p in procs:
        p.start()
    got = [results.get(timeout=120) for _ in procs]
    machine = shares_pct(before, cpu_ticks())
    for p in procs:
        p.join(timeout=30)
        if p.is_alive():
            p.kill()
    wall = max(w for _, role, w, _ in got if role == "agent")
    per_step_us = {f"{role}{label}": cpu / steps * 1e6 for label, role, _, cpu in got}
    agents = [per_step_us[f"agent{lab}"] + per_step_us[f"autopilot{lab}"] for lab in labels if lab]
    return {
        "scenario": scenario_name, "codecs": codecs, "bus": bus, "paced_hz": paced_hz, "steps": steps,
        "x_real_time": steps / (paced_hz or outer_rate_hz or scenario.outer_rate_hz) / wall,
        "cpu_per_step_us": {k: round(v, 1) for k, v in sorted(per_step_us.items())},
        "cpu_per_vehicle_step_us": round(statistics.median(agents), 1),
        "cpu_total_per_step_us": round(sum(per_step_us.values()), 1),
        **(machine or {}),  # the machine over the whole run, start-up included (bridge/runs/host_load.py)
    }
