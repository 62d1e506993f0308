"""The secured estimate bus without a router (bridge/bus/security.py, bridge/bus/certs.py): the
ACL made from the scenario, credentials, certificates and router configs (docs/design/security.md)."""
from __future__ import annotations

import json

import pytest

from bridge.bus.certs import make_certs
from bridge.bus.security import acl_config, agent_reads, parse_credentials, read_password, router_config
from bridge.bus.wire import alive_key, estimate_key, leader_key
from bridge.bus.config import BusConfig
from bridge.scenario.reader import load_scenario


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
