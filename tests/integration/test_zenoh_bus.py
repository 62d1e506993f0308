"""Zenoh estimate bus: real peer sessions on free loopback ports (the configs alone are
tests/unit/test_bus_config.py)."""
from __future__ import annotations

import json
import logging
import socket
import threading
import time
import uuid

import pytest
import zenoh

from estimate_samples import assert_same, make_msg

from bridge.bus.wire import alive_key, encode_estimate, estimate_key, leader_key
from bridge.swarm.ports import free_tcp_ports
from bridge.bus.config import BusConfig, peer_mesh_configs
from bridge.bus.zenoh_bus import EstimateBus
from sim.network import Channel, ChannelSpec, NetworkModel

LINK_TIMEOUT_S = 5.0


def mesh(n, swarm):
    """A full peer mesh of n sessions on free loopback ports."""
    return peer_mesh_configs(n, swarm, ports=free_tcp_ports(n))


# ------------------------------------------------------------------------------------ sessions

@pytest.fixture
def swarm():
    return f"t{uuid.uuid4().hex[:10]}"


@pytest.fixture
def opened():
    """Opens buses and raw sessions; closes all of them whatever the test does."""
    things = []

    def bus(cfg, label, neighbours, **kw):
        b = EstimateBus(cfg, label, neighbours, **kw)
        things.append(b)
        return b.open()

    def raw(cfg):
        s = zenoh.open(cfg.to_zenoh_config())
        things.append(s)
        return s

    yield bus, raw
    for t in reversed(things):
        t.close()


def wait_sees_token(session, swarm, label, timeout_s=LINK_TIMEOUT_S):
    """A raw session waits for a bus's token: the bus's subscribers are then known to it."""
    seen = threading.Event()
    sub = session.liveliness().declare_subscriber(alive_key(swarm, label), lambda s: seen.set(), history=True)
    try:
        assert seen.wait(timeout_s), f"token of {label} never seen"
    finally:
        sub.undeclare()


def eventually(pred, timeout_s=LINK_TIMEOUT_S):
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.01)
    return pred()


def test_three_buses_exchange_messages_only_with_their_neighbours(swarm, opened):
    bus, _ = opened
    c = mesh(3, swarm)
    leader, b1, b2 = bus(c[0], 0, []), bus(c[1], 1, [0, 2]), bus(c[2], 2, [1])
    assert b1.wait_alive([0, 2], LINK_TIMEOUT_S) and b2.wait_alive([1], LINK_TIMEOUT_S)
    assert leader.wait_alive([1, 2], LINK_TIMEOUT_S)

    leader.publish(make_msg(label=0, step=-1, t_s=0.0, seed=0.5))
    b2.publish(make_msg(label=2, step=-1, t_s=0.0, seed=2.0))
    b1.publish(make_msg(label=1, step=-1, t_s=0.0, seed=1.0))
    assert b1.wait_for({0: -1, 2: -1}, LINK_TIMEOUT_S)
    assert b2.wait_for({1: -1}, LINK_TIMEOUT_S)
    assert_same(b1.latest(0), make_msg(label=0, step=-1, seed=0.5))
    assert_same(b1.latest(2), make_msg(label=2, step=-1, seed=2.0))
    assert_same(b2.latest(1), make_msg(label=1, step=-1, seed=1.0))
    assert leader.wait_for({}, 0.0)  # no neighbours: nothing to wait for
    assert b1.received == {0: 1, 2: 1} and not b1.dropped and not b2.dropped


def test_wait_for_returns_when_the_step_arrives_and_times_out_otherwise(swarm, opened):
    bus, _ = opened
    c = mesh(2, swarm)
    a, b = bus(c[0], 1, [2]), bus(c[1], 2, [1])
    assert a.wait_alive([2], LINK_TIMEOUT_S) and b.wait_alive([1], LINK_TIMEOUT_S)

    t0 = time.monotonic()
    assert not a.wait_for({2: 0}, 0.2)
    assert 0.19 <= time.monotonic() - t0 < 1.0

    timer = threading.Timer(0.2, lambda: b.publish(make_msg(label=2, step=0)))
    t0 = time.monotonic()
    timer.start()
    try:
        assert a.wait_for({2: 0}, LINK_TIMEOUT_S)
    finally:
        timer.join()
    assert time.monotonic() - t0 < 1.0
    assert a.latest(2).step == 0
    assert not a.wait_for({2: 1}, 0.05)  # step 0 is in, step 1 is not


def test_garbled_and_foreign_payloads_are_dropped_and_counted(swarm, opened):
    bus, raw = opened
    c = mesh(2, swarm)
    b1 = bus(c[0], 1, [0, 2])
    s = raw(c[1])
    wait_sees_token(s, swarm, 1)

    s.put(estimate_key(swarm, 2), b"garbage")  # garbled
    s.put(estimate_key(swarm, 2), encode_estimate(make_msg(label=5, step=3)))  # a non-neighbour on a neighbour's key
    s.put(leader_key(swarm), encode_estimate(make_msg(label=2, step=3)))  # wrong key for the label
    s.put(estimate_key(swarm, 5), encode_estimate(make_msg(label=5, step=3)))  # not subscribed
    bad_version = bytearray(encode_estimate(make_msg(label=2, step=3)))
    bad_version[3] = 9
    s.put(estimate_key(swarm, 2), bytes(bad_version))
    s.delete(estimate_key(swarm, 2))
    # the bus keeps working: a good message after the bad ones (same session and key: in order)
    s.put(estimate_key(swarm, 2), encode_estimate(make_msg(label=2, step=4)))
    s.put(leader_key(swarm), encode_estimate(make_msg(label=0, step=4)))

    assert b1.wait_for({2: 4, 0: 4}, LINK_TIMEOUT_S)
    assert b1.dropped == {"length": 1, "label": 2, "version": 1, "delete": 1}
    assert b1.received == {2: 1, 0: 1}
    assert b1.latest(2).step == 4


def test_stale_and_repeated_steps_are_dropped(swarm, opened):
    bus, _ = opened
    c = mesh(2, swarm)
    a, b = bus(c[0], 1, [2]), bus(c[1], 2, [1])
    assert b.wait_alive([1], LINK_TIMEOUT_S)
    for step, seed in [(5, 0.0), (3, 1.0), (5, 2.0), (6, 3.0)]:
        b.publish(make_msg(label=2, step=step, seed=seed))
    assert a.wait_for({2: 6}, LINK_TIMEOUT_S)
    assert a.dropped == {"stale": 2} and a.received == {2: 2}
    assert_same(a.latest(2), make_msg(label=2, step=6, seed=3.0))


def test_a_neighbour_whose_session_closes_is_noticed_and_logged(swarm, opened, caplog):
    bus, _ = opened
    c = mesh(3, swarm)
    lost = []
    got = threading.Event()
    a = bus(c[0], 1, [2], on_neighbour_lost=lambda j: (lost.append(j), got.set()))
    b = bus(c[1], 2, [1])
    other = bus(c[2], 3, [])
    assert a.wait_alive([2, 3], LINK_TIMEOUT_S)
    assert a.alive == {2, 3} and a.lost == set()

    caplog.set_level(logging.WARNING, logger="bridge.bus")
    t0 = time.monotonic()
    b.close()
    assert got.wait(2.0), "neighbour loss not noticed within 2 s"
    assert time.monotonic() - t0 < 2.0
    assert lost == [2] and a.lost == {2} and a.alive == {3}
    assert any("neighbour 2 lost" in r.getMessage() for r in caplog.records)

    other.close()  # not a neighbour: leaves alive, but no loss is reported
    assert eventually(lambda: a.alive == set())
    assert lost == [2] and a.lost == {2}


def test_a_lost_neighbour_that_comes_back_is_alive_again(swarm, opened):
    bus, _ = opened
    c = mesh(2, swarm)
    a = bus(c[0], 1, [2])
    b = bus(c[1], 2, [1])
    assert a.wait_alive([2], LINK_TIMEOUT_S)
    b.close()
    assert eventually(lambda: a.lost == {2})
    b2 = bus(c[1], 2, [1])
    assert a.wait_alive([2], LINK_TIMEOUT_S) and a.lost == set()
    assert b2.wait_alive([1], LINK_TIMEOUT_S)
    b2.publish(make_msg(label=2, step=0))
    assert a.wait_for({2: 0}, LINK_TIMEOUT_S)


def test_closing_a_bus_reports_no_loss_and_unblocks_waiters(swarm, opened):
    bus, _ = opened
    c = mesh(2, swarm)
    lost = []
    a = bus(c[0], 1, [2], on_neighbour_lost=lost.append)
    bus(c[1], 2, [1])
    assert a.wait_alive([2], LINK_TIMEOUT_S)
    result = []
    waiter = threading.Thread(target=lambda: result.append(a.wait_for({2: 100}, 10.0)))
    waiter.start()
    time.sleep(0.05)
    t0 = time.monotonic()
    a.close()
    waiter.join(2.0)
    assert result == [False] and time.monotonic() - t0 < 2.0
    a.close()  # idempotent
    assert lost == [] and not a.is_open


def test_a_real_time_bus_applies_the_emulated_network_on_receipt(swarm, opened):
    bus, _ = opened
    c = mesh(2, swarm)
    spec = ChannelSpec(loss=0.3, delay_ms=40.0, seed=3)
    a = bus(c[0], 1, [2], network=NetworkModel(edges={(2, 1): spec}))
    b = bus(c[1], 2, [1])
    assert a.wait_alive([2], LINK_TIMEOUT_S) and b.wait_alive([1], LINK_TIMEOUT_S)
    fates = Channel(spec, 2, 1)
    kept = [s for s in range(40) if not fates.fate(s).lost]
    t0 = time.monotonic()
    for step in range(40):
        b.publish(make_msg(label=2, step=step))
    assert eventually(lambda: a.latest(2) is not None)
    assert time.monotonic() - t0 >= 0.039  # held for the channel's delay
    assert eventually(lambda: a.latest(2).step == kept[-1])
    assert a.emulated_lost == {2: 40 - len(kept)} and a.received == {2: len(kept)}
    assert [s for s in range(40) if a.get(2, s) is not None] == kept[-8:]  # the last HISTORY_STEPS


def test_publish_refuses_another_agents_message(swarm, opened):
    bus, _ = opened
    a = bus(mesh(1, swarm)[0], 1, [])
    with pytest.raises(ValueError, match="label 2"):
        a.publish(make_msg(label=2))


def test_a_listen_port_in_use_is_a_clear_error(swarm):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        bus = EstimateBus(BusConfig(swarm, listen=[f"tcp/127.0.0.1:{port}"]), 1, [])
        with pytest.raises(RuntimeError, match=f"agent 1 failed to open.*127.0.0.1:{port}"):
            bus.open()
        assert not bus.is_open


def test_free_tcp_ports_are_distinct():
    ports = free_tcp_ports(8)
    assert len(set(ports)) == 8


def test_a_peer_started_before_the_other_connects_once_it_is_up(swarm, opened):
    bus, _ = opened
    port_a, port_b = free_tcp_ports(2)
    a = bus(BusConfig(swarm, listen=[f"tcp/127.0.0.1:{port_a}"], connect=[f"tcp/127.0.0.1:{port_b}"]), 1, [2])
    time.sleep(0.3)  # a's first connect has failed by now; it retries in the background
    b = bus(BusConfig(swarm, listen=[f"tcp/127.0.0.1:{port_b}"]), 2, [1])
    assert a.wait_alive([2], 2.0) and b.wait_alive([1], 2.0)
    b.publish(make_msg(label=2, step=0))
    assert a.wait_for({2: 0}, LINK_TIMEOUT_S)


def test_client_buses_talk_through_a_router(swarm, opened):
    bus, raw = opened
    (port,) = free_tcp_ports(1)
    router_cfg = zenoh.Config()
    router_cfg.insert_json5("mode", '"router"')
    router_cfg.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{port}"]))
    router_cfg.insert_json5("scouting/multicast/enabled", "false")
    router = zenoh.open(router_cfg)
    try:
        cfg = BusConfig(swarm, mode="client", connect=[f"tcp/127.0.0.1:{port}"])
        lost = []
        a, b = bus(cfg, 1, [0], on_neighbour_lost=lost.append), bus(cfg, 0, [])
        assert a.wait_alive([0], LINK_TIMEOUT_S) and b.wait_alive([1], LINK_TIMEOUT_S)
        b.publish(make_msg(label=0, step=3))
        assert a.wait_for({0: 3}, LINK_TIMEOUT_S)
        b.close()
        assert eventually(lambda: lost == [0], 2.0)
    finally:
        router.close()  # the buses are closed by the fixture
