"""`formation router --listen ENDPOINT`: the swarm's Zenoh router, for a swarm that spans
machines (bridge/bus/security.py says what it enforces).

Runs the eclipse-zenoh package's own router mode in this process (no separate binary):
listens on the endpoints given, optionally with TLS (``--tls-dir``: a ``formation certs``
directory; the router presents ``<host>.pem``, the host being ``--tls-host`` or the listen
endpoint's address), user/password authentication (``--auth``: a ``user:password`` file) and
the access-control list made from a scenario (``--acl``). Prints one line on stdout once it
listens, ``READY listen=<endpoint>[,<endpoint>...] tls=<on|off> auth=<on|off> acl=<on|off>``,
then runs until SIGINT/SIGTERM. Zenoh's own warnings (refused sessions, for one) go to stderr.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import threading

from bridge.nodes.protocol import Said


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--listen", action="append", required=True, metavar="ENDPOINT",
                   help="endpoint to listen on, e.g. tls/10.0.0.1:7447 or tcp/127.0.0.1:7447 (repeatable)")
    p.add_argument("--tls-dir", default=None, metavar="DIR", help="TLS: a directory made by `formation certs`")
    p.add_argument("--tls-host", default=None, metavar="NAME",
                   help="which certificate of --tls-dir the router presents (default: the listen address)")
    p.add_argument("--auth", default=None, metavar="FILE", help="user/password authentication: user:password lines")
    p.add_argument("--acl", default=None, metavar="SCENARIO",
                   help="access control made from this scenario: agent k puts only on its own keys, reads only "
                        "its neighbours' (needs --auth)")
    p.add_argument("--swarm", default=None, help="swarm id of the ACL (default: the scenario's)")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")


def build_config(args):
    from bridge.bus.security import acl_config, router_config

    acl = None
    if args.acl is not None:
        if args.auth is None:
            raise ValueError("--acl needs --auth: the list grants rights to the agents' user names")
        from bridge.scenario.reader import load_scenario
        acl = acl_config(load_scenario(args.acl), args.swarm)
    return router_config(args.listen, tls_dir=args.tls_dir, tls_host=args.tls_host, auth_file=args.auth, acl=acl)


def run(args: argparse.Namespace) -> int:
    import zenoh

    from sim.scenario import ScenarioError

    try:
        cfg = build_config(args)
    except (ScenarioError, OSError, ValueError) as exc:
        print(f"formation router: {exc}", file=sys.stderr)
        return 2
    # Zenoh's log writes to file descriptor 1: point it at stderr, keep stdout for READY.
    sys.stdout.flush()
    ready_out = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    zenoh.init_log_from_env_or("warn")
    try:
        session = zenoh.open(cfg)
    except zenoh.ZError as exc:
        print(f"formation router: cannot listen on {', '.join(args.listen)}: {exc}", file=sys.stderr)
        return 1
    stop = threading.Event()
    old = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        print(f"{Said.READY.value} listen={','.join(args.listen)} tls={'on' if args.tls_dir else 'off'} "
              f"auth={'on' if args.auth else 'off'} acl={'on' if args.acl else 'off'}", file=ready_out, flush=True)
        stop.wait(args.duration)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        session.close()
    return 0
