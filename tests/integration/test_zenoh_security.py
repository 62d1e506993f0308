"""The secured estimate bus (DESIGN.md "Security"): certificates, credentials, the ACL made from
the scenario, and a real `formation router` (TLS, user/password, ACL) on 127.0.0.1 attacked by
real Zenoh clients. Each attack test prints one row of the README's attack table
(``ATTACK <name> | attempts | accepted | what the victim logged``; run with ``-s``)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import zenoh

from estimate_samples import make_msg

from bridge.bus.certs import make_certs
from bridge.bus.wire import alive_key, encode_estimate, estimate_key, leader_key
from bridge.swarm.ports import free_tcp_ports
from bridge.scenario.reader import load_scenario
from bridge.bus.config import BusConfig
from bridge.bus.zenoh_bus import EstimateBus
from bridge.bus.security import acl_config, agent_reads, parse_credentials, read_password, router_config

ATTEMPTS = 20
PASSWORDS = {k: f"secret-{k}-{os.urandom(4).hex()}" for k in range(4)}


# ------------------------------------------------------------------------------ pure parts

def test_the_acl_lets_each_agent_put_only_on_its_own_keys_and_read_only_its_neighbours():
    paper = load_scenario("paper")
    acl = acl_config(paper)
    assert acl["enabled"] and acl["default_permission"] == "deny"
    rules = {r["id"]: r for r in acl["rules"]}
    assert agent_reads(paper) == {0: [1], 1: [0, 2, 3], 2: [1, 3], 3: [1, 2]}
    for k, reads in agent_reads(paper).items():
        policy = next(p for p in acl["policies"] if p["subjects"] == [f"agent{k}"])
        mine = [rules[r] for r in policy["rules"]]
        puts_in = {e for r in mine if "put" in r["messages"] and "ingress" in r["flows"] for e in r["key_exprs"]}
        assert puts_in == {leader_key("paper") if k == 0 else estimate_key("paper", k)}
        tokens_in = {e for r in mine if "liveliness_token" in r["messages"] and "ingress" in r["flows"]
                     for e in r["key_exprs"]}
        assert tokens_in == {alive_key("paper", k)}
        read = {e for r in mine if "put" in r["messages"] and "egress" in r["flows"] for e in r["key_exprs"]}
        assert read == {leader_key("paper") if j == 0 else estimate_key("paper", j) for j in reads}
    assert {s["id"]: s["usernames"] for s in acl["subjects"]} == {f"agent{k}": [f"agent{k}"] for k in range(4)}


def test_credentials_files_are_parsed_strictly_and_passwords_stay_out_of_reprs(tmp_path):
    assert parse_credentials("# swarm\nagent1:pw:with:colons\n\nagent2:x\n") == {"agent1": "pw:with:colons",
                                                                                 "agent2": "x"}
    for bad, words in [("agent1\n", "line 1"), ("agent1:a\nagent1:b\n", "appears twice"), (":pw\n", "line 1")]:
        with pytest.raises(ValueError, match=words):
            parse_credentials(bad)
    f = tmp_path / "auth.txt"
    f.write_text("agent1:pw1\n")
    assert read_password(f, "agent1") == "pw1"
    with pytest.raises(ValueError, match="no line for user 'agent2'"):
        read_password(f, "agent2")
    cfg = BusConfig("s", mode="client", connect=["tls/10.0.0.1:7447"], tls_root_ca="/ca.pem",
                    username="agent1", password="pw1")
    assert "pw1" not in repr(cfg)
    z = cfg.to_zenoh_config()
    assert json.loads(z.get_json("transport/auth/usrpwd/user")) == "agent1"
    assert json.loads(z.get_json("transport/link/tls/root_ca_certificate")) == "/ca.pem"
    with pytest.raises(ValueError, match="both or neither"):
        BusConfig("s", mode="client", connect=["tls/h:1"], username="agent1")
    with pytest.raises(ValueError, match="tls/"):
        BusConfig("s", mode="client", connect=["tcp/h:1"], tls_root_ca="/ca.pem")


def test_certs_make_a_ca_and_host_certificates_it_signed(tmp_path):
    from cryptography import x509

    written = make_certs(tmp_path, ["10.211.0.1", "router.lab"])
    ca = x509.load_pem_x509_certificate(written["ca"].read_bytes())
    for name, kind in (("10.211.0.1", x509.IPAddress), ("router.lab", x509.DNSName)):
        cert = x509.load_pem_x509_certificate(written[name].read_bytes())
        cert.verify_directly_issued_by(ca)
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert [str(v) for v in sans.get_values_for_type(kind)] == [name]
        assert (tmp_path / f"{name}.key").stat().st_mode & 0o777 == 0o600
    assert (tmp_path / "ca.key").stat().st_mode & 0o777 == 0o600
    more = make_certs(tmp_path, ["host2"])  # the CA is reused
    x509.load_pem_x509_certificate(more["host2"].read_bytes()).verify_directly_issued_by(ca)
    with pytest.raises(ValueError, match="neither an IP address nor a DNS name"):
        make_certs(tmp_path, ["../etc"])


def test_a_router_config_names_what_is_missing(tmp_path):
    with pytest.raises(ValueError, match="must be tls/"):
        router_config(["tcp/127.0.0.1:7447"], tls_dir=tmp_path)
    with pytest.raises(ValueError, match="formation certs .* --host 127.0.0.1"):
        router_config(["tls/127.0.0.1:7447"], tls_dir=tmp_path)
    with pytest.raises(ValueError, match="--tls-host"):
        router_config(["tls/0.0.0.0:7447"], tls_dir=tmp_path)
    bad = tmp_path / "auth.txt"
    bad.write_text("nocolon\n")
    with pytest.raises(ValueError, match="line 1"):
        router_config(["tcp/127.0.0.1:7447"], auth_file=bad)


# ------------------------------------------------------------------------------ a real router

@pytest.fixture(scope="module")
def router(tmp_path_factory):
    """`formation router` with TLS, user/password and the paper ACL on a free port; stopped by PID."""
    d = tmp_path_factory.mktemp("router")
    make_certs(d / "tls", ["127.0.0.1"])
    auth = d / "auth.txt"
    auth.write_text("".join(f"agent{k}:{pw}\n" for k, pw in PASSWORDS.items()))
    auth.chmod(0o600)
    endpoint = f"tls/127.0.0.1:{free_tcp_ports(1)[0]}"
    err = open(d / "router.stderr", "w")
    env = {**os.environ, "RUST_LOG": "warn,zenoh_transport::unicast::establishment=debug"}
    proc = subprocess.Popen([sys.executable, "-m", "bridge.cli", "router", "--listen", endpoint, "--tls-dir",
                             str(d / "tls"), "--auth", str(auth), "--acl", "paper"],
                            stdout=subprocess.PIPE, stderr=err, text=True, env=env)
    try:
        line = proc.stdout.readline()
        assert line.startswith("READY") and "tls=on auth=on acl=on" in line, (line, (d / "router.stderr").read_text())
        yield {"endpoint": endpoint, "ca": str(d / "tls" / "ca.pem"), "stderr": d / "router.stderr", "pid": proc.pid}
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                os.kill(proc.pid, signal.SIGKILL)
                proc.wait()
        err.close()


def _agent_config(router, k: int, password: str | None = None) -> BusConfig:
    return BusConfig("paper", mode="client", connect=(router["endpoint"],), tls_root_ca=router["ca"],
                     username=f"agent{k}", password=PASSWORDS[k] if password is None else password)


@pytest.fixture
def victim(router):
    """Agent 1's bus (reads 0, 2 and 3), through the router."""
    bus = EstimateBus(_agent_config(router, 1), 1, [0, 2, 3]).open()
    yield bus
    bus.close()


def _row(name: str, attempts: int, accepted: int, logged: str) -> None:
    print(f"\nATTACK {name} | {attempts} | {accepted} | {logged}")


def test_attack_a_rogue_zenoh_client_without_credentials_gets_nothing_in(router, victim):
    tries = [BusConfig("paper", mode="client", connect=(router["endpoint"],), tls_root_ca=router["ca"]),  # no user
             _agent_config(router, 2, password="guessed"),  # a real user name, a wrong password
             BusConfig("paper", mode="client", connect=(router["endpoint"].replace("tls/", "tcp/"),))]  # no TLS
    before = router["stderr"].read_text().count("Invalid password")
    opened = 0
    for i in range(ATTEMPTS):
        cfg = tries[i % len(tries)]
        try:
            session = zenoh.open(cfg.to_zenoh_config())
        except zenoh.ZError:
            continue
        opened += 1  # a session it got: publish what agent 2 would
        session.put(estimate_key("paper", 2), encode_estimate(make_msg(label=2, step=5, t_s=0.02, seed=2.0)))
        session.close()
    time.sleep(0.5)
    assert opened == 0
    assert victim.received == {} and not victim.dropped
    assert victim.alive == set()
    refused = router["stderr"].read_text().count("Invalid password") - before
    assert refused == len(range(1, ATTEMPTS, 3))  # the router logs each wrong password
    _row("rogue Zenoh client without credentials (none, wrong password, no TLS)", ATTEMPTS, opened,
         f"victim bus: received {dict(victim.received)}, dropped {dict(victim.dropped)}; router: "
         f"{refused} x 'UsrPwd extension - Recv OpenSyn. Invalid password', the others refused at the TLS/auth "
         "handshake (the client's open fails: 'Unable to connect')")


def test_attack_valid_credentials_publishing_on_another_agents_key_are_dropped_by_the_router(router, victim):
    """Agent 2's own credentials, used to publish as agent 3 (a neighbour of both), as the
    leader, and as agent 1 itself, and to declare agent 3's liveliness token: the router's
    ACL drops all of it; agent 2's own key still gets through."""
    session = zenoh.open(_agent_config(router, 2).to_zenoh_config())
    try:
        token = session.liveliness().declare_token(alive_key("paper", 3))
        forged = [(estimate_key("paper", 3), make_msg(label=3, step=5, t_s=0.02, seed=3.0)),
                  (leader_key("paper"), make_msg(label=0, step=5, t_s=0.02, seed=0.5)),
                  (estimate_key("paper", 1), make_msg(label=1, step=5, t_s=0.02, seed=1.0))]
        time.sleep(0.3)
        for i in range(ATTEMPTS):
            key, msg = forged[i % len(forged)]
            session.put(key, encode_estimate(msg))
        session.put(estimate_key("paper", 2), encode_estimate(make_msg(label=2, step=5, t_s=0.02, seed=2.0)))
        assert victim.wait_for({2: 5}, 5.0)  # the control: agent 2's own key is delivered
        time.sleep(0.5)
        token.undeclare()
    finally:
        session.close()
    accepted = victim.received[0] + victim.received[3]
    assert accepted == 0 and victim.latest(3) is None and victim.latest(0) is None
    assert victim.received == {2: 1} and not victim.dropped
    assert 3 not in victim.alive and 3 not in victim.lost
    _row("valid credentials (agent 2) publishing on agent 3's, the leader's and agent 1's keys", ATTEMPTS + 1,
         accepted, f"victim bus: received {dict(victim.received)} (agent 2's own key, the control), dropped "
         f"{dict(victim.dropped)}, agent 3 never alive; router: dropped by the ACL (logged at trace level only)")


# ------------------------------------------------------------------------------ clocks across hosts

def test_the_router_stamps_show_how_far_this_hosts_clock_is_off(router):
    """A host whose clock runs 0.5 s ahead sees its neighbours' router-stamped messages 0.5 s
    late; a synchronised one sees them within milliseconds (the delivery)."""
    ahead = EstimateBus(_agent_config(router, 1), 1, [0, 2, 3], wall_clock=lambda: time.time() + 0.5).open()
    synced = EstimateBus(_agent_config(router, 3), 3, [1, 2]).open()
    sender = EstimateBus(_agent_config(router, 2), 2, [1, 3]).open()
    try:
        assert ahead.clock_offset_s is None  # nothing stamped yet
        for step in range(5):
            sender.publish(make_msg(label=2, step=step, t_s=0.004 * step, seed=2.0))
            time.sleep(0.01)
        assert ahead.wait_for({2: 4}, 5.0) and synced.wait_for({2: 4}, 5.0)
        assert 0.5 <= ahead.clock_offset_s < 0.5 + 0.02
        assert 0.0 <= synced.clock_offset_s < 0.02
    finally:
        for bus in (ahead, synced, sender):
            bus.close()
