"""The setpoint checks and the stream of accepted setpoints (sim/setpoints.py)."""
from __future__ import annotations

import math

import numpy as np

from sim.setpoints import AttitudeTarget, SetpointStream, check_attitude_setpoint

LEVEL_Q = (1.0, 0.0, 0.0, 0.0)


def check(q=LEVEL_Q, thrust=0.5, rates=None, previous=None):
    return check_attitude_setpoint(q, thrust, rates, previous, LEVEL_Q if previous else None, 0.4,
                                   (0.0, 0.0, 0.0), 0.3)


def test_check_gives_paper_attitude_and_keeps_the_previous_for_ignored_fields():
    att, q, tn, ff = check()
    assert q == LEVEL_Q and tn == 0.5 and ff is None
    np.testing.assert_allclose(att, (0.0, math.pi / 2, 0.0), atol=1e-12)  # NED yaw 0 = paper psi pi/2
    prev = AttitudeTarget((0.1, 0.2, 0.3), 10.0, None)
    assert check(None, 0.6, previous=prev)[:3] == ((0.1, 0.2, 0.3), LEVEL_Q, 0.6)  # thrust-only
    assert check(thrust=None, previous=prev)[2] == 0.4  # attitude-only: the previous thrust
    assert check(thrust=None)[2] == 0.3  # ... or hover without one


def test_check_refuses_malformed_and_singular_input():
    assert check(q=("a", 0, 0, 0)) == "malformed quaternion"
    assert check(q=(1.0, 0.0, 0.0)) == "non-finite quaternion"
    assert check(rates=(0.1, 0.2)) == "non-finite body rates"
    assert check(rates=("x", 0, 0)) == "malformed body rates"
    pitch_90 = (math.cos(math.pi / 4), 0.0, math.sin(math.pi / 4), 0.0)  # NED pitch +90 deg
    assert check(q=pitch_90, rates=(0.1, 0.0, 0.0)) == "body-rate feed-forward at pitch +-90 deg"


def test_stream_counts_without_gaps_and_restarts_after_one():
    st = SetpointStream(thrust_full_scale_n=20.0, hover_thrust_norm=0.3)
    for k in range(3):
        assert st.offer(LEVEL_Q, 0.5, None, 0.1 * k, 1.0, (0.0, 0.0, 0.0)) is None
    assert (st.count, st.since_s, st.last_s, st.accepted) == (3, 0.0, 0.2, 3)
    assert st.target.thrust_n == 10.0
    assert not st.lost(1.2, 1.0) and st.lost(1.2001, 1.0)
    assert st.offer(LEVEL_Q, 2.0, None, 5.0, 1.0, (0.0, 0.0, 0.0)) == "thrust outside 0..1"
    assert st.count == 3 and st.accepted == 3  # a refused setpoint changes nothing
    assert st.offer(LEVEL_Q, 0.5, None, 5.0, 1.0, (0.0, 0.0, 0.0)) is None
    assert (st.count, st.since_s, st.accepted) == (1, 5.0, 4)
