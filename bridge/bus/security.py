"""Securing the estimate bus across machines (docs/design/security.md): credentials files, the
access-control list made from a scenario, and the Zenoh router's configuration.

Credentials file (Zenoh's usrpwd ``dictionary_file`` format): one ``user:password`` per line;
blank lines and lines starting with ``#`` are skipped. The router reads the whole swarm's; each
host's agents may be given a file with only their own lines. Agent k logs in as ``agent<k>``.
Passwords never travel on a command line: processes are given the file's path.

Access control (``acl_config``): default deny; user ``agent<k>`` may
- put on its own key only (``formation/<swarm>/leader`` for 0, ``formation/<swarm>/est/<k>``
  otherwise) and declare its own liveliness token ``formation/<swarm>/alive/<k>``;
- subscribe to, and be sent, the keys of the agents it reads (a follower: its neighbours in the
  scenario's graph; the leader: the followers it paces on in lockstep), and watch liveliness
  ``formation/<swarm>/alive/*``, of which the router forwards only those agents' tokens.
Anything else (another agent's key, another swarm, queries, deletes) is dropped by the router.

Router (``router_config``): Zenoh's own router mode (``zenoh.open`` of a config with mode
"router"; no separate binary), multicast scouting off, listening on the given endpoints,
optionally TLS (``tls/HOST:PORT`` endpoints; a certificate and key from ``formation certs``),
user/password authentication and the ACL.
"""
from __future__ import annotations

import json
from pathlib import Path

from bridge.bus.wire import alive_key, check_swarm, publish_key
from sim.scenario import Scenario


def agent_username(label: int) -> str:
    return f"agent{int(label)}"


def parse_credentials(text: str, where: str = "credentials file") -> dict[str, str]:
    """``user:password`` lines -> {user: password}; ValueError naming the line otherwise."""
    users: dict[str, str] = {}
    for n, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        user, sep, password = line.partition(":")
        if not sep or not user or not password or any(c.isspace() for c in user):
            raise ValueError(f"{where} line {n}: want user:password")
        if user in users:
            raise ValueError(f"{where} line {n}: user {user!r} appears twice")
        users[user] = password
    return users


def read_password(path: str | Path, user: str) -> str:
    """The password of ``user`` in a credentials file; ValueError naming the file and user."""
    users = parse_credentials(Path(path).read_text(), str(path))
    if user not in users:
        raise ValueError(f"credentials file {path} has no line for user {user!r}")
    return users[user]


def agent_reads(scenario: Scenario) -> dict[int, list[int]]:
    """The labels whose estimates each agent subscribes to (as bridge/cli/agent.py does)."""
    leader_children = sorted(i for (j, i) in scenario.graph.edges if j == 0)
    reads = {0: leader_children}
    for f in scenario.followers:
        reads[f.label] = sorted(scenario.graph.neighbours(f.label))
    return reads


def acl_config(scenario: Scenario, swarm_id: str | None = None) -> dict:
    """The router's ``access_control`` section for a scenario (module docstring)."""
    swarm = check_swarm(swarm_id or scenario.swarm_id)
    rules, subjects, policies = [], [], []
    for k, reads in sorted(agent_reads(scenario).items()):
        user = agent_username(k)
        own = [
            {"id": f"{user}-put", "messages": ["put"], "flows": ["ingress"], "permission": "allow",
             "key_exprs": [publish_key(swarm, k)]},
            # the router tells a publisher which subscribers want its key (Zenoh 1.x sends a
            # client's puts only where a subscriber is declared): without it no put leaves
            {"id": f"{user}-put-interest", "messages": ["declare_subscriber"], "flows": ["egress"],
             "permission": "allow", "key_exprs": [publish_key(swarm, k)]},
            {"id": f"{user}-token", "messages": ["liveliness_token"], "flows": ["ingress"], "permission": "allow",
             "key_exprs": [alive_key(swarm, k)]},
            {"id": f"{user}-watch", "messages": ["declare_liveliness_subscriber", "liveliness_query"],
             "flows": ["ingress"], "permission": "allow", "key_exprs": [f"formation/{swarm}/alive/*"]},
        ]
        if reads:
            own += [
                # reading is declaring a subscriber (ingress) and being sent the puts (egress);
                # never a put of its own on them (one rule for both flows would allow ingress puts)
                {"id": f"{user}-subscribe", "messages": ["declare_subscriber"], "flows": ["ingress"],
                 "permission": "allow", "key_exprs": [publish_key(swarm, j) for j in reads]},
                {"id": f"{user}-read", "messages": ["put"], "flows": ["egress"],
                 "permission": "allow", "key_exprs": [publish_key(swarm, j) for j in reads]},
                {"id": f"{user}-alive", "messages": ["liveliness_token", "reply"], "flows": ["egress"],
                 "permission": "allow", "key_exprs": [alive_key(swarm, j) for j in reads]},
            ]
        rules += own
        subjects.append({"id": user, "usernames": [user]})
        policies.append({"id": f"{user}-policy", "rules": [r["id"] for r in own], "subjects": [user]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def _host_of(endpoint: str) -> str:
    addr = endpoint.partition("/")[2].split("#")[0]
    host = addr.rpartition(":")[0]
    return host.strip("[]")


def router_tls_files(tls_dir: str | Path, host: str) -> dict[str, str]:
    """The CA, certificate and key a router uses from a ``formation certs`` directory."""
    d = Path(tls_dir)
    files = {"root_ca_certificate": d / "ca.pem", "listen_certificate": d / f"{host}.pem",
             "listen_private_key": d / f"{host}.key"}
    for what, path in files.items():
        if not path.is_file():
            raise ValueError(f"TLS directory {d}: no {path.name} ({what}); make it with "
                             f"`formation certs {d} --host {host}`")
    return {k: str(v) for k, v in files.items()}


def router_config(listen: list[str], *, tls_dir: str | Path | None = None, tls_host: str | None = None,
                  auth_file: str | Path | None = None, acl: dict | None = None):
    """The ``zenoh.Config`` of the swarm's router (module docstring). No I/O beyond checking
    that the files it names exist and parse."""
    import zenoh

    if not listen:
        raise ValueError("a router needs at least one --listen endpoint, e.g. tls/0.0.0.0:7447")
    for ep in listen:
        proto, sep, addr = ep.partition("/")
        if not sep or not proto or not addr:
            raise ValueError(f"endpoint must look like 'tls/10.0.0.1:7447', got {ep!r}")
        if tls_dir is not None and proto != "tls":
            raise ValueError(f"with --tls-dir every endpoint must be tls/..., got {ep!r}")
    cfg = zenoh.Config()
    cfg.insert_json5("mode", '"router"')
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    cfg.insert_json5("connect/endpoints", "[]")
    cfg.insert_json5("scouting/multicast/enabled", "false")
    cfg.insert_json5("scouting/gossip/enabled", "false")
    if tls_dir is not None:
        host = tls_host or _host_of(listen[0])
        if host in ("", "0.0.0.0", "::"):
            raise ValueError("the router listens on a wildcard address: name its certificate with --tls-host NAME")
        for key, path in router_tls_files(tls_dir, host).items():
            cfg.insert_json5(f"transport/link/tls/{key}", json.dumps(path))
    if auth_file is not None:
        parse_credentials(Path(auth_file).read_text(), str(auth_file))  # a bad file fails here, clearly
        cfg.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(str(Path(auth_file).resolve())))
    if acl is not None:
        cfg.insert_json5("access_control", json.dumps(acl))
    return cfg
