"""MAVLink 2 signing (bridge/mavlink/signing.py) without a socket: the signature check against
pymavlink's own, and the vehicle keys on disk (docs/design/security.md)."""
from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink.signing import (BAD_SIGNATURE, NEW_STREAM_WINDOW, REPLAYED, UNSIGNED, SignatureCheck,
                                    ensure_vehicle_keys, key_from_passphrase, load_signing_key,
                                    signing_timestamp_now)
from mavlink_samples import KEY, setpoint_bytes, signed_encoder


def test_the_check_accepts_a_fresh_signed_packet_once_and_names_what_it_refuses():
    check = SignatureCheck(KEY)
    enc = signed_encoder(KEY)
    good = setpoint_bytes(enc)
    assert check.check(good, 2, 191) is None
    assert check.check(good, 2, 191) == REPLAYED  # the same bytes again
    assert check.check(setpoint_bytes(enc), 2, 191) is None  # the next one moves on
    assert check.check(setpoint_bytes(mavlink.MAVLink(None, 2, 191)), 2, 191) == UNSIGNED
    assert check.check(setpoint_bytes(signed_encoder(bytes(32 * [7]))), 2, 191) == BAD_SIGNATURE
    tampered = bytearray(setpoint_bytes(enc))
    tampered[20] ^= 0x01
    assert check.check(bytes(tampered), 2, 191) == BAD_SIGNATURE


def test_an_old_capture_on_a_new_stream_is_refused_though_pymavlinks_parser_would_take_it():
    """A packet signed with the right key two minutes ago, on a stream this side has not seen
    (another link id, or an autopilot that restarted): pymavlink's parser starts its clock at 0
    and takes it; ours starts at the wall clock and refuses anything a minute older."""
    old = setpoint_bytes(signed_encoder(KEY, link_id=7, timestamp=signing_timestamp_now() - 2 * NEW_STREAM_WINDOW))
    assert SignatureCheck(KEY).check(old, 2, 191) == REPLAYED
    parser = mavlink.MAVLink(None)
    parser.signing.secret_key = KEY
    assert parser.parse_buffer(old)[0].get_type() == "SET_ATTITUDE_TARGET"  # why we do not use its check
    recent = setpoint_bytes(signed_encoder(KEY, link_id=7, timestamp=signing_timestamp_now() - NEW_STREAM_WINDOW // 2))
    assert SignatureCheck(KEY).check(recent, 2, 191) is None


def test_a_forged_future_timestamp_does_not_lock_the_genuine_sender_out():
    """pymavlink records a packet's timestamp before it compares the signature: one forged
    packet stamped far ahead makes every genuine one "old". Ours compares the signature first."""
    enc = signed_encoder(KEY)
    forged = bytearray(setpoint_bytes(signed_encoder(bytes(32 * [9]), timestamp=signing_timestamp_now() + 10**9)))
    check = SignatureCheck(KEY)
    assert check.check(setpoint_bytes(enc), 2, 191) is None
    assert check.check(bytes(forged), 2, 191) == BAD_SIGNATURE
    assert check.check(setpoint_bytes(enc), 2, 191) is None
    theirs = mavlink.MAVLink(None)
    theirs.signing.secret_key, theirs.robust_parsing = KEY, True
    theirs.parse_buffer(setpoint_bytes(enc))
    theirs.parse_buffer(bytes(forged))
    assert theirs.parse_buffer(setpoint_bytes(enc))[0].get_type() == "BAD_DATA"  # locked out


def test_vehicle_keys_are_made_private_with_a_passphrase_mavproxy_can_use(tmp_path):
    paths = ensure_vehicle_keys(tmp_path / "keys", [1, 2])
    for k, path in paths.items():
        assert path.stat().st_size == 32 and path.stat().st_mode & 0o777 == 0o600
        passphrase = (tmp_path / "keys" / f"vehicle{k}.passphrase").read_text().strip()
        assert (tmp_path / "keys" / f"vehicle{k}.passphrase").stat().st_mode & 0o777 == 0o600
        assert load_signing_key(path) == key_from_passphrase(passphrase) == path.read_bytes()
    assert paths[1].read_bytes() != paths[2].read_bytes()
    again = ensure_vehicle_keys(tmp_path / "keys", [1, 2])  # reused, not remade
    assert again[1].read_bytes() == paths[1].read_bytes()
    with pytest.raises(ValueError, match="vehicle3.key does not exist"):
        ensure_vehicle_keys(tmp_path / "keys", [3], make_missing=False)
