"""`formation certs DIR --host NAME...`: a throw-away CA and one TLS certificate per host, for
tests and labs (bridge/bus/certs.py). Give ``DIR/ca.pem`` to every agent (``--zenoh-tls-ca``) and
``--tls-dir DIR`` to the router, whose certificate must be named for the address the agents
connect to (an IP address or a DNS name)."""
from __future__ import annotations

import argparse
import sys


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", help="output directory (an existing CA in it is reused)")
    p.add_argument("--host", action="append", required=True, metavar="NAME",
                   help="a host to make a certificate for: IP address or DNS name (repeatable)")
    p.add_argument("--days", type=int, default=30, help="validity in days (default 30)")


def run(args: argparse.Namespace) -> int:
    from bridge.bus.certs import make_certs

    try:
        written = make_certs(args.dir, args.host, args.days)
    except (OSError, ValueError) as exc:
        print(f"formation certs: {exc}", file=sys.stderr)
        return 2
    for name, path in written.items():
        print(f"{name}: {path}" + ("" if name == "ca" else f" (key {path.with_suffix('.key')}, mode 0600)"))
    return 0
