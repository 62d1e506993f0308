"""The Zenoh estimate bus without a session (bridge/bus/zenoh_bus.py): its configs, and a
constructor that does no I/O."""
from __future__ import annotations

import json

import pytest

from estimate_samples import make_msg

from bridge.bus.config import BusConfig, peer_mesh_configs
from bridge.bus.zenoh_bus import EstimateBus


def test_default_config_is_peer_without_scouting():
    cfg = BusConfig("s1", listen=["tcp/127.0.0.1:7999"], connect=["tcp/127.0.0.1:7998"])
    assert cfg.listen == ("tcp/127.0.0.1:7999",)
    z = cfg.to_zenoh_config()
    assert json.loads(z.get_json("mode")) == "peer"
    assert json.loads(z.get_json("scouting/multicast/enabled")) is False
    assert json.loads(z.get_json("scouting/gossip/enabled")) is False
    assert json.loads(z.get_json("listen/endpoints")) == ["tcp/127.0.0.1:7999"]
    assert json.loads(z.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7998"]


def test_client_mode_goes_through_a_router():
    z = BusConfig("s1", mode="client", connect=["tcp/10.0.0.1:7447"]).to_zenoh_config()
    assert json.loads(z.get_json("mode")) == "client"
    assert json.loads(z.get_json("connect/endpoints")) == ["tcp/10.0.0.1:7447"]


@pytest.mark.parametrize("kwargs, words", [
    (dict(mode="router"), "mode"),
    (dict(mode="client"), "router's endpoint"),
    (dict(mode="client", connect=["tcp/h:1"], listen=["tcp/h:2"]), "does not listen"),
    (dict(listen="tcp/127.0.0.1:1"), "list of endpoints"),
    (dict(connect=["127.0.0.1:1"]), "endpoint"),
    (dict(lease_ms=0), "lease_ms"),
    (dict(connect_retry_init_ms=2000), "connect_retry"),
])
def test_bad_config_is_refused_naming_the_field(kwargs, words):
    with pytest.raises(ValueError, match=words):
        BusConfig("s1", **kwargs)


def test_peer_mesh_connects_every_session_to_all_others():
    cfgs = peer_mesh_configs(4, "s1", ports=[7101, 7102, 7103, 7104])
    listens = [c.listen[0] for c in cfgs]
    assert len(set(listens)) == 4 and all(ep.startswith("tcp/127.0.0.1:") for ep in listens)
    for i, c in enumerate(cfgs):
        assert set(c.connect) == set(listens) - {listens[i]} and c.mode == "peer"
    assert peer_mesh_configs(1, "s1", ports=[7101])[0].connect == ()
    with pytest.raises(ValueError, match="distinct"):
        peer_mesh_configs(2, "s1", ports=[5000, 5000])


def test_constructor_does_no_io_and_checks_labels():
    bus = EstimateBus(BusConfig("s1"), 1, [0, 2])
    assert not bus.is_open and bus.alive == set() and bus.latest(2) is None
    with pytest.raises(RuntimeError, match="not open"):
        bus.publish(make_msg(label=1))
    with pytest.raises(ValueError, match="own neighbour"):
        EstimateBus(BusConfig("s1"), 1, [1])
    with pytest.raises(ValueError, match="not a neighbour"):
        bus.latest(3)
    with pytest.raises(ValueError, match="not a neighbour"):
        bus.wait_for({3: 0}, 0.0)
