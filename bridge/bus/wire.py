"""The estimate bus's wire format: the payload of an EstimateMessage and the Zenoh keys it
travels on (docs/design/zenoh.md). Pure: bytes and strings in and out, no session.

Keys: ``formation/<swarm>/est/<label>`` (a follower's message), ``formation/<swarm>/leader``
(the leader's, label 0), liveliness tokens ``formation/<swarm>/alive/<label>``.

Wire payload, version 1 (``PAYLOAD_VERSION``), little-endian, no padding, 190 bytes
---------------------------------------------------------------------------------
======  ======  =========  ===========================================================
offset  bytes   type       field
======  ======  =========  ===========================================================
0       3       bytes      magic ``b"FMN"``
3       1       u8         version = 1
4       2       u16        label (0 = leader, 1..N followers); must match the key's label
6       8       i64        step: outer step index, >= -1 (the initial publication is -1)
14      8       f64        t_s: sim time [s] the values hold at (docs/design/time.md)
22      168     21 x f64   the vectors of ``agents.messages.FIELDS_3``, in that order,
                           3 components each (x East, y North, z Up: ENU inertial frame):
                           p_est_m [m], p_est_rate_mps [m/s], v_est_mps [m/s],
                           v_est_rate_mps2 [m/s^2], p_m [m], v_mps [m/s], a_mps2 [m/s^2]
======  ======  =========  ===========================================================

Version 2 is version 1 (with version = 2) followed by the plan of the pipelined observer
exchange (agents/observer.py): at offset 190 a u16 count n (1..600), then n f64, the planned
rates (M steps x position and velocity x 3 axes). A message without a plan goes as version 1.

Every number must be finite. ``encode_estimate`` and ``decode_estimate`` are the only code that
writes or reads this layout; ``decode_estimate`` raises ``PayloadError`` (a ValueError whose
``reason`` is one of ``PAYLOAD_REASONS``) naming what is wrong. A change of layout bumps the
version; a receiver refuses versions it does not know.
"""
from __future__ import annotations

import math
import struct

import numpy as np

from agents.messages import FIELDS_3, EstimateMessage

PAYLOAD_MAGIC = b"FMN"
PAYLOAD_VERSION = 1
PAYLOAD_VERSION_PLAN = 2  # version 1 plus the pipelined exchange's plan
AXES = 3  # components of each vector of FIELDS_3
_HEADER = struct.Struct("<3sBHqd")
_BODY = struct.Struct(f"<{AXES * len(FIELDS_3)}d")
PAYLOAD_SIZE = _HEADER.size + _BODY.size  # 190 bytes for version 1
_PLAN_COUNT = struct.Struct("<H")
_PLAN_VALUE = struct.Struct("<d")
_VERSION_AT = len(PAYLOAD_MAGIC)  # the version byte follows the magic
PLAN_MAX = 600
LABEL_MAX = 0xFFFF
STEP_MIN = -1

# Reasons a received payload is refused (PayloadError.reason).
PAYLOAD_REASONS = ("length", "magic", "version", "label", "step", "non_finite", "magnitude", "invalid")
# The largest magnitude any value may have (|x| in m, m/s, m/s^2, s): a finite 1e300 would overflow
# the laws; nothing a vehicle can do comes near it.
VALUE_MAX = 1e7

_KEY_FORBIDDEN = set("/*$?#@ ")


class PayloadError(ValueError):
    """A received payload is not a valid EstimateMessage; ``reason`` is one of PAYLOAD_REASONS."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


# ---------------------------------------------------------------------------------------------
# Payload

def encode_estimate(msg: EstimateMessage) -> bytes:
    """The version-1 wire payload of ``msg`` (layout in the module docstring)."""
    if not 0 <= msg.label <= LABEL_MAX:
        raise ValueError(f"label must be in 0..{LABEL_MAX}, got {msg.label}")
    if not STEP_MIN <= msg.step <= 2**63 - 1:
        raise ValueError(f"step must be >= {STEP_MIN} and fit in int64, got {msg.step}")
    if not msg.plan:
        return _HEADER.pack(PAYLOAD_MAGIC, PAYLOAD_VERSION, msg.label, msg.step, msg.t_s) + _BODY.pack(*msg.flat)
    if len(msg.plan) > PLAN_MAX:
        raise ValueError(f"plan of {len(msg.plan)} values exceeds {PLAN_MAX}")
    return (_HEADER.pack(PAYLOAD_MAGIC, PAYLOAD_VERSION_PLAN, msg.label, msg.step, msg.t_s) + _BODY.pack(*msg.flat)
            + _PLAN_COUNT.pack(len(msg.plan)) + struct.pack(f"<{len(msg.plan)}d", *msg.plan))


def decode_estimate(data: bytes | bytearray | memoryview, expected_label: int | None = None) -> EstimateMessage:
    """Parse a version-1 payload; ``expected_label`` is the label of the key it arrived on.

    Raises
    ------
    PayloadError
        naming the problem: wrong length, magic or version, a label that does not match the
        key, a step below -1, the first non-finite field (``t_s`` or e.g. ``v_mps[2]``), or
        anything else EstimateMessage refuses (reason "invalid").
    """
    data = bytes(data)
    versions = (PAYLOAD_VERSION, PAYLOAD_VERSION_PLAN)
    tagged = len(data) > _VERSION_AT and data[:_VERSION_AT] == PAYLOAD_MAGIC
    if tagged and data[_VERSION_AT] not in versions:
        raise PayloadError("version", f"payload version {data[_VERSION_AT]} unknown (expected one of {versions})")
    plan_n = 0
    if tagged and data[_VERSION_AT] == PAYLOAD_VERSION_PLAN:
        if len(data) < PAYLOAD_SIZE + _PLAN_COUNT.size:
            raise PayloadError("length", f"payload length {len(data)} bytes, too short for version 2")
        (plan_n,) = _PLAN_COUNT.unpack_from(data, PAYLOAD_SIZE)
        expected = PAYLOAD_SIZE + _PLAN_COUNT.size + _PLAN_VALUE.size * plan_n
        if not 1 <= plan_n <= PLAN_MAX or len(data) != expected:
            raise PayloadError("length", f"payload length {len(data)} bytes with a plan of {plan_n} values, "
                                         f"expected {expected} (plan 1..{PLAN_MAX})")
    elif len(data) != PAYLOAD_SIZE:
        raise PayloadError("length", f"payload length {len(data)} bytes, expected {PAYLOAD_SIZE}")
    magic, version, label, step, t_s = _HEADER.unpack_from(data, 0)
    if magic != PAYLOAD_MAGIC:
        raise PayloadError("magic", f"payload magic {magic!r}, expected {PAYLOAD_MAGIC!r}")
    if expected_label is not None and label != expected_label:
        raise PayloadError("label", f"payload label {label} does not match the key's label {expected_label}")
    if step < STEP_MIN:
        raise PayloadError("step", f"payload step {step} is below {STEP_MIN}")
    if not math.isfinite(t_s):
        raise PayloadError("non_finite", f"payload field t_s is not finite ({t_s})")
    if abs(t_s) > VALUE_MAX:
        raise PayloadError("magnitude", f"payload field t_s is {t_s:g} s, beyond {VALUE_MAX:g}")
    values = _BODY.unpack_from(data, _HEADER.size)
    if not math.isfinite(sum(values)):  # NaN and inf survive the sum (so may huge finite values)
        for i, x in enumerate(values):
            if not math.isfinite(x):
                raise PayloadError("non_finite", f"payload field {FIELDS_3[i // AXES]}[{i % AXES}] is not finite ({x})")
    if max(values) > VALUE_MAX or min(values) < -VALUE_MAX:
        i = max(range(len(values)), key=lambda n: abs(values[n]))
        raise PayloadError("magnitude", f"payload field {FIELDS_3[i // AXES]}[{i % AXES}] is {values[i]:g}, "
                                        f"beyond {VALUE_MAX:g}")
    plan = struct.unpack_from(f"<{plan_n}d", data, PAYLOAD_SIZE + _PLAN_COUNT.size) if plan_n else ()
    if plan_n and not math.isfinite(sum(plan)):
        raise PayloadError("non_finite", "payload field plan is not finite")
    if plan_n and (max(plan) > VALUE_MAX or min(plan) < -VALUE_MAX):
        raise PayloadError("magnitude", f"payload field plan holds a value beyond {VALUE_MAX:g}")
    try:
        return EstimateMessage.from_flat(label, step, t_s, values, None, plan)
    except ValueError as exc:  # whatever else the schema refuses
        raise PayloadError("invalid", f"payload refused by EstimateMessage: {exc}") from exc


# ---------------------------------------------------------------------------------------------
# Keys

def check_swarm(swarm: str) -> str:
    if not isinstance(swarm, str) or not swarm or _KEY_FORBIDDEN & set(swarm):
        raise ValueError(f"swarm id must be a non-empty key chunk without any of '/*$?#@ ', got {swarm!r}")
    return swarm


def check_label(label: int) -> int:
    if isinstance(label, bool) or not isinstance(label, (int, np.integer)) or not 0 <= label <= LABEL_MAX:
        raise ValueError(f"label must be an integer in 0..{LABEL_MAX}, got {label!r}")
    return int(label)


def leader_key(swarm: str) -> str:
    """``formation/<swarm>/leader``: the leader's (label 0) state."""
    return f"formation/{check_swarm(swarm)}/leader"


def estimate_key(swarm: str, label: int) -> str:
    """``formation/<swarm>/est/<label>`` for a follower (label >= 1)."""
    if check_label(label) == 0:
        raise ValueError("the leader (label 0) publishes on leader_key, not on an est key")
    return f"formation/{check_swarm(swarm)}/est/{label}"


def publish_key(swarm: str, label: int) -> str:
    """Where ``label`` publishes its EstimateMessage: the leader key for 0, its est key otherwise."""
    return leader_key(swarm) if check_label(label) == 0 else estimate_key(swarm, label)


def alive_key(swarm: str, label: int) -> str:
    """``formation/<swarm>/alive/<label>``: the liveliness token of agent ``label``."""
    return f"formation/{check_swarm(swarm)}/alive/{check_label(label)}"


def _parse_label(text: str) -> int:
    if not text.isdigit() or (len(text) > 1 and text[0] == "0"):
        raise ValueError(f"label chunk {text!r} is not a canonical decimal integer")
    return check_label(int(text))


def label_from_key(swarm: str, key: str) -> int:
    """The publisher's label from a message key of ``swarm`` (leader key -> 0).

    Raises ValueError for any other key: another swarm, an alive key, ``est/0``, a bad label.
    """
    prefix = f"formation/{check_swarm(swarm)}/"
    key = str(key)
    if not key.startswith(prefix):
        raise ValueError(f"key {key!r} is not in swarm {swarm!r}")
    rest = key[len(prefix):]
    if rest == "leader":
        return 0
    kind, _, tail = rest.partition("/")
    if kind != "est" or "/" in tail:
        raise ValueError(f"key {key!r} is not an estimate or leader key")
    label = _parse_label(tail)
    if label == 0:
        raise ValueError(f"key {key!r}: the leader publishes on {leader_key(swarm)!r}")
    return label


def label_from_alive_key(swarm: str, key: str) -> int:
    """The label of a liveliness token key ``formation/<swarm>/alive/<label>``."""
    prefix = f"formation/{check_swarm(swarm)}/alive/"
    key = str(key)
    if not key.startswith(prefix) or "/" in key[len(prefix):]:
        raise ValueError(f"key {key!r} is not an alive key of swarm {swarm!r}")
    return _parse_label(key[len(prefix):])
