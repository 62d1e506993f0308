"""MAVLink 2 signing for the swarm: keys, key files, and the check of an incoming packet's
signature (docs/design/security.md).

Keys. One 32-byte secret per vehicle, shared by its autopilot and its agent only. A key file
holds 32 raw bytes, or 64 hex digits, or else a passphrase, hashed with SHA-256 into the key
(what MAVProxy's ``signing key <passphrase>`` does). ``formation run --signing`` makes, per
vehicle, ``vehicle<k>.key`` (the 32 bytes, mode 0600) from a random passphrase kept beside it in
``vehicle<k>.passphrase`` (0600): MAVProxy can only be given a key as a passphrase.

The check (``SignatureCheck``). pymavlink's own check (``MAVLink.check_signature``) records a
packet's timestamp for its stream *before* it compares the signature, so one forged packet
with a far-future timestamp and any signature makes every later genuine packet of that stream
look "old" (a denial of service), and it cannot say why a packet failed. This check, as the
MAVLink signing specification orders it: the signature first, then the timestamp against the
stream (link id, system, component), and only a packet that passes both moves the stream on.
- a stream's timestamps must strictly increase: a replay (the same bytes again, or any older
  packet) is refused as "replayed or old timestamp";
- a new stream must not start more than ``NEW_STREAM_WINDOW`` (one minute, as pymavlink and
  the specification say) behind this side's clock, which starts at the wall clock (not at 0,
  as pymavlink's parser does, which accepts any old capture on a fresh stream) and follows the
  newest timestamp accepted;
- a packet without a signature is "unsigned"; one whose signature does not match the key
  (wrong key, altered bytes) is "bad signature".
"""
from __future__ import annotations

import hashlib
import os
import secrets
import struct
import time
from pathlib import Path

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01 00:00 UTC: timestamps count 10 us from here
NEW_STREAM_WINDOW = 60 * 100_000  # 1 minute, in 10 us units
SIGNATURE_LEN = 13  # link id (1), timestamp (6), signature (6)
IFLAG_SIGNED = 0x01
KEY_LEN = 32

# Reasons a packet fails the check (SignatureCheck.check)
UNSIGNED, BAD_SIGNATURE, REPLAYED = "unsigned", "bad signature", "replayed or old timestamp"


def signing_timestamp_now() -> int:
    """The current wall time in MAVLink signing units (10 us since 2015-01-01)."""
    return int((time.time() - SIGNING_EPOCH_UNIX_S) * 1e5)


def key_from_passphrase(passphrase: str | bytes) -> bytes:
    """SHA-256 of the passphrase: MAVProxy's ``signing key`` / ``signing setup`` derivation."""
    raw = passphrase.encode("ascii") if isinstance(passphrase, str) else passphrase
    return hashlib.sha256(raw).digest()


def load_signing_key(path: str | os.PathLike) -> bytes:
    """A 32-byte key from a file: 32 raw bytes, or 64 hex digits, or else a passphrase hashed
    with SHA-256. Refuses an empty file (``readable_by_others`` tells whether to warn)."""
    path = Path(path)
    data = path.read_bytes()
    text = data.strip()
    if len(text) == 2 * KEY_LEN:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    if len(data) == KEY_LEN:
        return data
    if not text:
        raise ValueError(f"signing key file {path} is empty")
    return key_from_passphrase(text)


def readable_by_others(path: str | os.PathLike) -> bool:
    """Whether a key file's mode lets its group or anyone else read it (a key should be 0600)."""
    return bool(Path(path).stat().st_mode & 0o077)


def _write_private(path: Path, data: bytes) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def key_path(key_dir: str | os.PathLike, label: int) -> Path:
    return Path(key_dir) / f"vehicle{label}.key"


def ensure_vehicle_keys(key_dir: str | os.PathLike, labels, make_missing: bool = True) -> dict[int, Path]:
    """The key file of every vehicle label in ``key_dir``; missing ones are made (a random
    passphrase and the key it gives, both 0600) unless ``make_missing`` is False, in which case
    a missing key is an error naming the file. Every key is loaded once, so a bad one is refused
    here, before anything starts."""
    key_dir = Path(key_dir)
    key_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
    paths = {}
    for k in labels:
        path = key_path(key_dir, k)
        if not path.exists():
            if not make_missing:
                raise ValueError(f"no signing key for vehicle {k}: {path} does not exist")
            passphrase = secrets.token_urlsafe(32)  # 256 random bits, no whitespace (MAVProxy splits on it)
            _write_private(key_dir / f"vehicle{k}.passphrase", (passphrase + "\n").encode("ascii"))
            _write_private(path, key_from_passphrase(passphrase))
        load_signing_key(path)
        paths[k] = path
    return paths


class SignatureCheck:
    """Checks incoming MAVLink 2 packets against one key (module docstring: order and rules).

    ``clock`` gives the current signing timestamp (10 us units); injected for tests.
    """

    def __init__(self, key: bytes, clock=signing_timestamp_now) -> None:
        if len(key) != KEY_LEN:
            raise ValueError(f"a signing key has {KEY_LEN} bytes, got {len(key)}")
        self._key = bytes(key)
        self._clock = clock
        self._streams: dict[tuple[int, int, int], int] = {}
        self._newest = 0

    def check(self, msgbuf: bytes | bytearray, src_system: int, src_component: int) -> str | None:
        """None if the packet is correctly signed and fresh, else the reason it is not."""
        buf = bytes(msgbuf)
        if len(buf) < 10 + SIGNATURE_LEN or buf[0] != 0xFD or not buf[2] & IFLAG_SIGNED:
            return UNSIGNED
        expected = hashlib.sha256(self._key + buf[:-6]).digest()[:6]
        if not secrets.compare_digest(expected, buf[-6:]):
            return BAD_SIGNATURE
        link_id = buf[-SIGNATURE_LEN]
        low, high = struct.unpack("<IH", buf[-12:-6])
        timestamp = low | (high << 32)
        stream = (link_id, src_system, src_component)
        last = self._streams.get(stream)
        if last is not None:
            if timestamp <= last:
                return REPLAYED
        elif timestamp + NEW_STREAM_WINDOW < max(self._newest, self._clock()):
            return REPLAYED
        self._streams[stream] = timestamp
        self._newest = max(self._newest, timestamp)
        return None
