"""What one Zenoh message costs in CPU, against one raw UDP datagram (two processes, Python).

    python benchmarks/bench_zenoh_pingpong.py [--n 3000]

Two processes ping-pong a 190-byte payload (the estimate payload's size) N times, over a
Zenoh peer session on 127.0.0.1 (multicast off, as the swarm's bus), with a callback
subscriber and with a channel subscriber, each with Zenoh's default transport and with its
lowlatency transport (QoS off), and over a plain UDP socket. Prints the round trip
and the CPU of each side per round trip (one send and one receive). A lockstep step of the
paper swarm sends 4 Zenoh messages and receives 8, which is what bounds its speed
(docs/results/performance.md).
"""
from __future__ import annotations

import argparse
import json
import resource
import socket
import subprocess
import sys
import threading
import time

PAYLOAD = bytes(190)


def free_port(kind=socket.SOCK_STREAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def zenoh_side(role: str, mode: str, port_me: int, port_other: int, n: int) -> None:
    import zenoh
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"peer"')
    cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port_me}"]))
    cfg.insert_json5("connect/endpoints", json.dumps([f"tcp/127.0.0.1:{port_other}"]))
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/delay", "0")
    lowlatency = mode.endswith("+lowlatency")
    mode = mode.removesuffix("+lowlatency")
    if lowlatency:  # measured, not used by the swarm (bridge/bus/zenoh_bus.py says why)
        cfg.insert_json5("transport/unicast/lowlatency", "true")
        cfg.insert_json5("transport/unicast/qos/enabled", "false")
    session = zenoh.open(cfg)
    pub = session.declare_publisher(f"pingpong/{role}")
    key = "pingpong/pong" if role == "ping" else "pingpong/ping"
    got = [0]
    if mode == "thread":  # a FIFO channel drained by a receiver thread (bridge/bus/zenoh_bus.py)
        cond = threading.Condition()
        sub = session.declare_subscriber(key, zenoh.handlers.FifoChannel(64))

        def receive() -> None:
            try:
                while True:
                    sub.recv()
                    with cond:
                        got[0] += 1
                        cond.notify_all()
            except Exception:  # the subscriber is undeclared at close
                return
        threading.Thread(target=receive, daemon=True).start()

        def wait(k: int) -> None:
            with cond:
                while got[0] < k:
                    cond.wait(1.0)
    elif mode == "callback":
        cond = threading.Condition()

        def on_sample(_sample) -> None:
            with cond:
                got[0] += 1
                cond.notify_all()
        session.declare_subscriber(key, on_sample)

        def wait(k: int) -> None:
            with cond:
                while got[0] < k:
                    cond.wait(1.0)
    else:
        handler = zenoh.handlers.RingChannel(64) if mode == "ring" else zenoh.handlers.FifoChannel(64)
        sub = session.declare_subscriber(key, handler)

        def wait(k: int) -> None:
            while got[0] < k:
                sub.recv()
                got[0] += 1
    _run(role, n, lambda: pub.put(PAYLOAD), wait, f"zenoh, {mode}{' lowlatency' if lowlatency else ''}")
    time.sleep(0.5)
    session.close()


def udp_side(role: str, port_me: int, port_other: int, n: int) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", port_me))
    sock.settimeout(5.0)
    got = [0]

    def wait(k: int) -> None:
        while got[0] < k:
            sock.recv(2048)
            got[0] += 1
    _run(role, n, lambda: sock.sendto(PAYLOAD, ("127.0.0.1", port_other)), wait, "raw UDP")
    sock.close()


def _run(role: str, n: int, send, wait, what: str) -> None:
    time.sleep(1.5)  # both sides up and connected
    c0, t0 = cpu_s(), time.perf_counter()
    for k in range(1, n + 1):
        if role == "ping":
            send()
            wait(k)
        else:
            wait(k)
            send()
    t1, c1 = time.perf_counter(), cpu_s()
    if role == "ping":
        print(f"{what:34} round trip {1e6 * (t1 - t0) / n:6.0f} us   CPU per round trip, this side "
              f"{1e6 * (c1 - c0) / n:5.0f} us", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=3000)
    ap.add_argument("--side", nargs=5, metavar=("KIND", "ROLE", "PORT_ME", "PORT_OTHER", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.side:
        kind, role, me, other, n = args.side
        if kind == "udp":
            udp_side(role, int(me), int(other), int(n))
        else:
            zenoh_side(role, kind, int(me), int(other), int(n))
        return
    print(f"{args.n} round trips of {len(PAYLOAD)} bytes between two processes on 127.0.0.1")
    for kind in ("callback", "channel", "ring+lowlatency", "thread", "thread+lowlatency", "udp"):
        sock_kind = socket.SOCK_DGRAM if kind == "udp" else socket.SOCK_STREAM
        a, b = free_port(sock_kind), free_port(sock_kind)
        pong = subprocess.Popen([sys.executable, __file__, "--side", kind, "pong", str(b), str(a), str(args.n)])
        try:
            subprocess.run([sys.executable, __file__, "--side", kind, "ping", str(a), str(b), str(args.n)],
                           check=True, timeout=300)
            pong.wait(timeout=30)
        finally:
            if pong.poll() is None:
                pong.kill()


if __name__ == "__main__":
    main()
