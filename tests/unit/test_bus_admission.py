"""The estimate bus's admission checks (bridge/bus/admission.py) and counters
(bridge/bus/counters.py), without a session."""
from __future__ import annotations

import pytest

from estimate_samples import assert_same, make_msg

from bridge.bus.admission import DROP_REASONS, Refused, admit, check_not_future, check_step_time
from bridge.bus.counters import BusCounters
from bridge.bus.wire import PAYLOAD_REASONS, encode_estimate, estimate_key, leader_key

SWARM = "s1"
KEY2 = estimate_key(SWARM, 2)
DT_S = 0.01


def refusal(**kw) -> str:
    args = dict(label=2, key=KEY2, expected_key=KEY2, is_put=True, data=encode_estimate(make_msg(label=2, step=3)))
    args.update(kw)
    with pytest.raises(Refused) as exc:
        admit(args.pop("label"), args.pop("key"), args.pop("expected_key"), args.pop("is_put"), args.pop("data"),
              **args)
    assert exc.value.reason in DROP_REASONS
    return exc.value.reason


def test_a_good_sample_is_admitted_as_its_message():
    msg = make_msg(label=2, step=3, t_s=3 * DT_S, seed=1.5)
    got = admit(2, KEY2, KEY2, True, encode_estimate(msg), dt_s=DT_S, now_s=0.0, future_s=1.0)
    assert_same(got, msg)


def test_each_check_names_its_reason_in_order():
    assert refusal(is_put=False) == "delete"
    assert refusal(is_put=False, key=leader_key(SWARM)) == "delete"  # the first check that fails names it
    assert refusal(key=leader_key(SWARM)) == "foreign_key"
    assert refusal(data=b"garbage") == "length"
    assert refusal(data=encode_estimate(make_msg(label=5, step=3))) == "label"
    assert refusal(data=b"garbage", key=leader_key(SWARM)) == "foreign_key"


def test_every_drop_reason_is_a_payload_reason_or_a_bus_reason():
    assert set(PAYLOAD_REASONS) < set(DROP_REASONS) and len(set(DROP_REASONS)) == len(DROP_REASONS)


@pytest.mark.parametrize("t_s, refused", [(3 * DT_S, False), (4 * DT_S, False), (2 * DT_S, False),
                                          (4.5 * DT_S, True), (1.5 * DT_S, True)])
def test_a_stamp_more_than_one_step_off_the_step_is_refused(t_s, refused):
    msg = make_msg(label=2, step=3, t_s=t_s)
    if refused:
        with pytest.raises(Refused, match="step 3") as exc:
            check_step_time(msg, DT_S)
        assert exc.value.reason == "time"
    else:
        check_step_time(msg, DT_S)
    check_step_time(msg, None)  # no outer step: no check
    data = encode_estimate(msg)
    assert (refusal(data=data, dt_s=DT_S) == "time") if refused else admit(2, KEY2, KEY2, True, data, dt_s=DT_S)


def test_a_message_from_the_future_is_refused():
    msg = make_msg(label=2, step=3, t_s=5.0)
    check_not_future(msg, now_s=4.0, future_s=1.0)  # exactly future_s ahead: admitted
    check_not_future(msg, now_s=None, future_s=1.0)
    with pytest.raises(Refused, match="now 3.9") as exc:
        check_not_future(msg, now_s=3.9, future_s=1.0)
    assert exc.value.reason == "future"
    assert refusal(data=encode_estimate(msg), now_s=3.0) == "future"


def test_counters_count_by_reason_and_label_and_keep_the_smallest_clock_offset():
    c = BusCounters()
    assert c.clock_offset_s is None and not c.dropped and not c.received
    c.drop("stale"), c.drop("stale"), c.drop("time")
    c.accept(2), c.accept(1), c.accept(2)
    c.lose(1)
    assert c.dropped == {"stale": 2, "time": 1} and c.received == {2: 2, 1: 1} and c.emulated_lost == {1: 1}
    c.set_lost({1: 4, 2: 0})
    assert dict(c.emulated_lost) == {1: 4, 2: 0}  # lockstep's totals, zeros kept as they were
    c.stamp(100.5, 100.0), c.stamp(100.7, 100.6), c.stamp(101.0, 100.0)
    assert c.clock_offset_s == pytest.approx(0.1)
    got = c.received
    got[2] += 10  # a copy
    assert c.received[2] == 2
