"""The secured estimate bus (docs/design/security.md): a real `formation router` (TLS,
user/password, ACL) on 127.0.0.1 attacked by real Zenoh clients (the ACL, credentials and
certificates alone are tests/unit/test_bus_security.py). Each attack test prints one row of the attack table of docs/results/security-and-faults.md
(``ATTACK <name> | attempts | accepted | what the victim logged``; run with ``-s``)."""
from __future__ import annotations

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
from bridge.bus.config import BusConfig
from bridge.bus.zenoh_bus import EstimateBus

ATTEMPTS = 20
PASSWORDS = {k: f"secret-{k}-{os.urandom(4).hex()}" for k in range(4)}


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


def test_an_agent_listening_before_its_first_step_learns_its_clock_offset(router):
    """An agent checks its clock (bridge/nodes/engagement.py check_clock_skew) before its first
    step, having read nothing from its bus but listened (``EstimateBus.listen``, in place of
    its sleeps): the offset is learnt from samples handled as they arrive, to within the
    delivery (a sample handled late would overstate it by its wait)."""
    idle = EstimateBus(_agent_config(router, 1), 1, [0, 2, 3], wall_clock=lambda: time.time() + 0.2).open()
    sender = EstimateBus(_agent_config(router, 2), 2, [1, 3]).open()
    try:
        deadline = time.monotonic() + 5.0
        step = 0
        while idle.clock_offset_s is None and time.monotonic() < deadline:
            sender.publish(make_msg(label=2, step=step, t_s=0.004 * step, seed=2.0))
            step += 1
            idle.listen(0.02)
        assert idle.clock_offset_s is not None, "no router stamp counted while listening"
        assert 0.2 <= idle.clock_offset_s < 0.2 + 0.02
    finally:
        for bus in (idle, sender):
            bus.close()
