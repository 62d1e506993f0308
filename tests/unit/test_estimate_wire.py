"""The estimate bus's wire format (bridge/bus/wire.py): payload layout, validation, keys."""
from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents.messages import FIELDS_3, EstimateMessage
from estimate_samples import assert_same, make_msg

from bridge.bus.wire import (
    PAYLOAD_SIZE, VALUE_MAX, PayloadError, alive_key, decode_estimate, encode_estimate, estimate_key, label_from_alive_key,
    label_from_key, leader_key, publish_key,
)


# ------------------------------------------------------------------------------------ payload

finite = st.floats(min_value=-VALUE_MAX, max_value=VALUE_MAX, allow_nan=False)  # what the wire carries


@settings(max_examples=200, deadline=None)
@given(label=st.integers(0, 0xFFFF), step=st.integers(-1, 2**63 - 1), t_s=finite,
       values=st.lists(finite, min_size=21, max_size=21))
def test_payload_round_trip_is_exact_for_any_finite_values(label, step, t_s, values):
    vecs = {name: np.array(values[3 * k:3 * k + 3]) for k, name in enumerate(FIELDS_3)}
    msg = EstimateMessage(label=label, step=step, t_s=t_s, **vecs)
    data = encode_estimate(msg)
    assert len(data) == PAYLOAD_SIZE == 190
    assert_same(decode_estimate(data, expected_label=label), msg)
    assert_same(decode_estimate(data), msg)


def test_payload_layout_is_the_documented_one():
    msg = make_msg(label=258, step=-1, t_s=1.5)
    data = encode_estimate(msg)
    assert data[:4] == b"FMN\x01"
    assert struct.unpack_from("<Hqd", data, 4) == (258, -1, 1.5)
    body = struct.unpack_from("<21d", data, 22)
    assert body[:3] == tuple(msg.p_est_m) and body[-3:] == tuple(msg.a_mps2)


def test_decoded_vectors_are_owned_float_arrays():
    out = decode_estimate(encode_estimate(make_msg()))
    assert out.p_m.dtype == float and out.p_m.flags.writeable and out.p_m.shape == (3,)


def _patched(data: bytes, offset: int, fmt: str, value) -> bytes:
    buf = bytearray(data)
    struct.pack_into(fmt, buf, offset, value)
    return bytes(buf)


GOOD = encode_estimate(make_msg(label=2, step=7))
GOOD_PLAN = encode_estimate(EstimateMessage.from_flat(2, 7, 0.5, make_msg(label=2).flat, None,
                                                      tuple(0.25 * i for i in range(12))))


def test_a_plan_travels_as_version_2_and_back():
    msg = EstimateMessage.from_flat(2, 7, 0.5, make_msg(label=2).flat, None, tuple(0.25 * i for i in range(12)))
    data = encode_estimate(msg)
    assert data[3] == 2 and len(data) == 190 + 2 + 8 * 12
    assert decode_estimate(data, expected_label=2) == msg
    assert encode_estimate(make_msg())[3] == 1  # no plan: version 1, as before


@pytest.mark.parametrize("data, reason, words", [
    (GOOD[:-1], "length", ["length 189", "190"]),
    (GOOD + b"\0", "length", ["length 191"]),
    (b"", "length", ["length 0"]),
    (b"XYZ" + GOOD[3:], "magic", ["magic", "XYZ"]),
    (_patched(GOOD, 3, "<B", 3), "version", ["version 3"]),
    (_patched(GOOD, 3, "<B", 3)[:50], "version", ["version 3"]),
    (_patched(GOOD, 3, "<B", 2), "length", ["length 190", "version 2"]),  # a plan announced, none sent
    (GOOD_PLAN[:-1], "length", ["plan of 12"]),
    (_patched(GOOD_PLAN, 190, "<H", 0), "length", ["plan of 0"]),
    (_patched(GOOD_PLAN, 192 + 8 * 5, "<d", float("nan")), "non_finite", ["plan"]),
    (_patched(GOOD, 6, "<q", -2), "step", ["step -2"]),
    (_patched(GOOD, 14, "<d", float("nan")), "non_finite", ["t_s"]),
    (_patched(GOOD, 22 + 8 * 17, "<d", float("inf")), "non_finite", ["v_mps[2]"]),
    (_patched(GOOD, 22, "<d", float("-inf")), "non_finite", ["p_est_m[0]"]),
])
def test_every_payload_error_names_the_problem(data, reason, words):
    with pytest.raises(PayloadError) as info:
        decode_estimate(data, expected_label=2)
    assert info.value.reason == reason
    for word in words:
        assert word in str(info.value)
    assert isinstance(info.value, ValueError)


def test_label_that_does_not_match_the_key_is_refused():
    with pytest.raises(PayloadError, match="label 2 does not match the key's label 3") as info:
        decode_estimate(GOOD, expected_label=3)
    assert info.value.reason == "label"


@pytest.mark.parametrize("index", range(21))
def test_non_finite_component_is_named(index):
    data = _patched(GOOD, 22 + 8 * index, "<d", float("nan"))
    with pytest.raises(PayloadError, match=rf"{FIELDS_3[index // 3]}\[{index % 3}\]"):
        decode_estimate(data)


@pytest.mark.parametrize("offset, name", [(22, "p_est_m[0]"), (22 + 8 * 20, "a_mps2[2]"), (14, "t_s")])
def test_huge_finite_values_are_refused_naming_the_field(offset, name):
    """A finite 1e300 (or 1.7e308, whose sum overflows) would overflow the laws: refused by
    magnitude, naming the field; a large but plausible value passes."""
    for value in (1e300, -1.7e308, 1.01 * VALUE_MAX):
        with pytest.raises(PayloadError) as info:
            decode_estimate(_patched(GOOD, offset, "<d", value))
        assert info.value.reason == "magnitude" and name in str(info.value)
    decode_estimate(_patched(GOOD, offset, "<d", 0.99 * VALUE_MAX))


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.binary(max_size=400), st.binary(min_size=190 - 3, max_size=190 - 3).map(lambda b: b"FMN" + b)))
def test_random_bytes_only_ever_raise_payload_error(data):
    try:
        decode_estimate(data, expected_label=None)
    except PayloadError:
        pass


@pytest.mark.parametrize("label, step", [(70000, 0), (1, -2)])
def test_encode_refuses_what_the_layout_cannot_carry(label, step):
    with pytest.raises(ValueError):
        encode_estimate(make_msg(label=label, step=step))


# ------------------------------------------------------------------------------------ keys

def test_keys_follow_the_design_and_parse_back():
    assert leader_key("s1") == "formation/s1/leader"
    assert estimate_key("s1", 3) == "formation/s1/est/3"
    assert alive_key("s1", 0) == "formation/s1/alive/0"
    assert publish_key("s1", 0) == leader_key("s1") and publish_key("s1", 4) == estimate_key("s1", 4)
    assert label_from_key("s1", "formation/s1/leader") == 0
    assert label_from_key("s1", "formation/s1/est/12") == 12
    assert label_from_alive_key("s1", "formation/s1/alive/7") == 7


@pytest.mark.parametrize("key", [
    "formation/s2/est/1", "formation/s1/est/0", "formation/s1/est/01", "formation/s1/est/x",
    "formation/s1/est/1/extra", "formation/s1/alive/1", "formation/s1/est/70000", "other/s1/leader",
])
def test_foreign_keys_do_not_parse(key):
    with pytest.raises(ValueError):
        label_from_key("s1", key)


@pytest.mark.parametrize("swarm", ["", "a/b", "a*", "$x", 3])
def test_swarm_id_must_be_one_key_chunk(swarm):
    with pytest.raises(ValueError, match="swarm id"):
        leader_key(swarm)


def test_leader_has_no_est_key():
    with pytest.raises(ValueError, match="leader"):
        estimate_key("s1", 0)


