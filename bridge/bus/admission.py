"""Whether the estimate bus admits a received sample: the checks every sample of a neighbour's
key passes before the bus holds it, as pure functions (strings, bytes and numbers in; the
message, or ``Refused`` naming the reason, out), so that they are tested without a session.

In order, the first that fails names the reason (``DROP_REASONS``): a delete, not a put
("delete"); a key other than the neighbour's one exact key ("foreign_key"); the payload
(bridge/bus/wire.py ``decode_estimate``: ``PAYLOAD_REASONS``); a stamp more than one outer
step off the swarm's clock, step * dt_s ("time"); a stamp more than future_s after this agent's
sim time now ("future"), so that one forged step 2**62 cannot make every genuine message of that
neighbour stale. After admission the bus drops for one more reason, an older or repeated step
("stale", bridge/bus/inbox.py), and counts a sample whose handling raised ("callback_error").
"""
from __future__ import annotations

from agents.messages import EstimateMessage
from bridge.bus.wire import PAYLOAD_REASONS, PayloadError, decode_estimate

# Reasons a received payload is dropped (keys of EstimateBus.dropped).
DROP_REASONS = PAYLOAD_REASONS + ("foreign_key", "time", "future", "stale", "delete",
                                  "callback_error")
STEP_TIME_SLACK = 1e-6  # relative: the one-step bound on |t_s - step * dt_s| allows float rounding


class Refused(ValueError):
    """A sample the bus does not admit; ``reason`` is one of DROP_REASONS."""

    def __init__(self, reason: str, detail: str) -> None:
        super().__init__(detail)
        self.reason = reason


def check_step_time(msg: EstimateMessage, dt_s: float | None, key: str = "") -> None:
    """Refused("time") if the message's stamp is more than one outer step dt_s [s] from
    step * dt_s (the step index is the swarm's clock); no check without dt_s."""
    if dt_s is not None and abs(msg.t_s - msg.step * dt_s) > dt_s * (1.0 + STEP_TIME_SLACK):
        raise Refused("time", f"{key}: step {msg.step} stamped t = {msg.t_s:g} s (outer step {dt_s:g} s)")


def check_not_future(msg: EstimateMessage, now_s: float | None, future_s: float, key: str = "") -> None:
    """Refused("future") if the message is stamped more than future_s [s] after now_s (this
    agent's sim time); no check without now_s."""
    if now_s is not None and msg.t_s > now_s + future_s:
        raise Refused("future", f"{key}: stamped t = {msg.t_s:g} s, now {now_s:g} s")


def admit(label: int, key: str, expected_key: str, is_put: bool, data: bytes, *, dt_s: float | None = None,
          now_s: float | None = None, future_s: float = 1.0) -> EstimateMessage:
    """Neighbour ``label``'s message in a sample on ``key`` (its subscriber's key is
    ``expected_key``), or Refused naming the first check it fails (module docstring)."""
    if not is_put:
        raise Refused("delete", key)
    if key != expected_key:  # each subscriber is on one exact key (no wildcard)
        raise Refused("foreign_key", f"key {key!r} on the subscriber of {label}")
    try:
        msg = decode_estimate(data, expected_label=label)
    except PayloadError as exc:
        raise Refused(exc.reason, f"{key}: {exc}") from None
    check_step_time(msg, dt_s, key)
    check_not_future(msg, now_s, future_s, key)
    return msg
