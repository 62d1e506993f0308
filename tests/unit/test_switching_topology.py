"""The follower's law on a switching topology (docs/design/faults-network.md): a neighbour missing from
the inbox is out of the sums (a_ij = 0), with none left the vehicle holds, and a step that
comes late integrates the observer over the real interval."""
from __future__ import annotations

import numpy as np
import pytest

from agents.follower import FollowerCore
from agents.leader import leader_message
from agents.messages import EstimateMessage
from agents.observer import ObserverExchange, ObserverGains
from agents.position import PositionGains
from agents.thrust_attitude import REALISTIC
from sim.vehicle import VehicleParams

MODEL = VehicleParams().nominal()
OBS, POS = ObserverGains(), PositionGains()
OFFSETS = {0: np.zeros(3), 1: np.array([1.0, 0.0, 0.0]), 2: np.array([0.0, 2.0, 0.0])}
DT = 0.004


def core(neighbours, exchange=None, p_est0=(0.3, -0.2, 0.1)):
    return FollowerCore(1, neighbours, OFFSETS, MODEL, OBS, POS, REALISTIC, 0.0, np.array(p_est0), np.zeros(3),
                        True, DT, exchange)


def leader(k, t):
    return leader_message(k, t, np.array([0.0, 5.0, 0.0]), np.array([1.0, 0.0, 1.0]), np.array([0.0, -0.2, 0.0]))


def neighbour2(k, t, plan_size=0):
    return EstimateMessage(2, k, t, np.array([0.1, 5.1, 0.0]), np.array([1.0, 0.1, 1.0]), np.array([1.0, 0.0, 1.0]),
                           np.zeros(3), np.array([0.5, 7.0, 0.2]), np.array([0.9, 0.1, 1.1]), np.zeros(3),
                           plan=(0.5,) * plan_size)


def test_a_missing_neighbour_is_out_of_the_sums_exactly():
    """Stepping without neighbour 2's message equals the law on the graph without the edge."""
    both, alone = core({0: 1.0, 2: 1.0}), core({0: 1.0})
    for k in range(5):
        t = k * DT
        a = both.step(k, t, np.array([0.8, 0.0, -5.0]), np.zeros(3), {0: leader(k - 1, t - DT)}, 0.1)
        b = alone.step(k, t, np.array([0.8, 0.0, -5.0]), np.zeros(3), {0: leader(k - 1, t - DT)}, 0.1)
        np.testing.assert_array_equal(a.message.flat, b.message.flat)
        assert a.thrust_n == b.thrust_n
    # and back in: the weights return with the neighbour
    c = both.step(5, 5 * DT, np.array([0.8, 0.0, -5.0]), np.zeros(3), {0: leader(4, 4 * DT), 2: neighbour2(4, 4 * DT)}, 0.1)
    d = alone.step(5, 5 * DT, np.array([0.8, 0.0, -5.0]), np.zeros(3), {0: leader(4, 4 * DT)}, 0.1)
    assert not np.array_equal(c.message.flat, d.message.flat)


@pytest.mark.parametrize("exchange", [None, ObserverExchange("pipelined", 4, 0.5)])
def test_with_no_trusted_neighbour_the_vehicle_holds_and_the_estimate_dead_reckons(exchange):
    f = core({0: 1.0, 2: 1.0}, exchange)
    plan = f.exchange.plan_size
    f.step(0, 0.0, np.array([0.8, 0.0, -5.0]), np.zeros(3), {0: leader(-1, 0.0), 2: neighbour2(-1, 0.0, plan)}, 0.0)
    p_hold = np.array([3.0, -1.0, 2.0])
    out = f.step(1, DT, p_hold, np.zeros(3), {}, 0.0)
    assert f.holding
    v_est = f.v_est_mps
    # at the hold point, at rest: the command is gravity (and nothing else); level attitude
    np.testing.assert_allclose(out.u_mps2, [0.0, 0.0, MODEL.gravity_mps2], atol=1e-12)
    assert out.thrust_n == pytest.approx(MODEL.weight_n)
    # 1 m east of the hold point, the command pulls back west
    out = f.step(2, 2 * DT, p_hold + [1.0, 0.0, 0.0], np.zeros(3), {}, 0.0)
    assert out.u_mps2[0] < -5.0
    # the estimate moves on with its velocity estimate, which stays
    np.testing.assert_allclose(f.v_est_mps, v_est)
    np.testing.assert_allclose(out.message.p_est_rate_mps, v_est)
    back = f.step(3, 3 * DT, p_hold, np.zeros(3), {0: leader(2, 2 * DT)}, 0.0)
    assert not f.holding and np.isfinite(back.thrust_n)


def test_a_late_step_does_not_overshoot_the_observer():
    """Delta of (14) for a follower whose only neighbour is the leader is xhat - x0. A step 15
    periods late (a 60 ms stall) must land it on the exact solution of (14), not 15 times past
    it (what holding the last step's deadbeat rate over the stall did)."""
    f = core({0: 1.0}, p_est0=(0.002, 0.0, 0.0))
    still = leader_message(0, 0.0, np.zeros(3), np.zeros(3), np.zeros(3))
    f.step(0, 0.0, np.zeros(3), np.zeros(3), {0: still}, 0.0)
    f.step(1, 15 * DT, np.zeros(3), np.zeros(3), {0: still}, 0.0)  # the step after a stall
    x = f.p_est_m[0]
    # exact: |x(t)|^(1-a) = |x0|^(1-a) - (1-a) eta t, floored at 0
    a, eta = OBS.alpha[0], OBS.eta[0]
    exact = max(0.002 ** (1 - a) - (1 - a) * eta * 15 * DT, 0.0) ** (1 / (1 - a))
    assert abs(x - exact) < 1e-12
    assert x >= 0.0  # no overshoot through zero
