"""The auto modes' path (sim/goto.py): the reference's speed and acceleration limits, its stop
on the target, the cruise speed's parameters, and the mission items' yaw."""
from __future__ import annotations

import math

import pytest

from sim.goto import Approach, cruise_speed_mps, yaw_of_heading_deg

DT_S = 0.01
ACC_MPS2 = 3.0


def run(approach: Approach, target, speed_mps: float, n: int):
    return [approach.setpoint(target, speed_mps, ACC_MPS2, DT_S) for _ in range(n)]


def test_the_reference_accelerates_cruises_and_stops_on_the_target_within_its_limits():
    a = Approach()
    sps = run(a, (20.0, 0.0, 3.0), 4.0, 1500)
    speeds = [math.hypot(*sp.v_enu_mps[:2]) for sp in sps]
    accels = [math.hypot(*sp.a_enu_mps2[:2]) for sp in sps]
    assert max(speeds) == pytest.approx(4.0, abs=1e-9) and max(accels) <= ACC_MPS2 + 1e-9
    xs = [sp.p_enu_m[0] for sp in sps]
    assert xs == sorted(xs) and max(xs) <= 20.0 + 1e-9  # never past the target
    last = sps[-1]
    assert last.p_enu_m == (20.0, 0.0, 3.0) and last.v_enu_mps[:2] == (0.0, 0.0)
    assert math.isnan(last.v_enu_mps[2]) and math.isnan(last.a_enu_mps2[2])  # z: a position only


def test_a_turn_keeps_the_acceleration_limit_and_a_landing_descends():
    a = Approach()
    a.reset((0.0, 0.0, 5.0), (4.0, 0.0, 0.0))  # entered moving east
    sps = run(a, (0.0, 10.0, 5.0), 4.0, 800)  # a target to the north
    assert max(math.hypot(*sp.a_enu_mps2[:2]) for sp in sps) <= ACC_MPS2 + 1e-9
    assert max(sp.p_enu_m[0] for sp in sps) > 1.0  # carried on east while turning: no jump in velocity
    land = a.setpoint((0.0, 10.0, 5.0), 4.0, ACC_MPS2, DT_S, descent_mps=0.7)
    assert math.isnan(land.p_enu_m[2]) and land.v_enu_mps[2] == -0.7


def test_cruise_speed_is_the_requested_or_mpc_xy_cruise_at_most_mpc_xy_vel_max():
    params = {"MPC_XY_CRUISE": 5.0, "MPC_XY_VEL_MAX": 12.0}
    assert cruise_speed_mps(params) == 5.0 and cruise_speed_mps(params, -1.0) == 5.0
    assert cruise_speed_mps(params, 2.0) == 2.0 and cruise_speed_mps(params, 30.0) == 12.0


@pytest.mark.parametrize("heading_deg, psi_rad", [(0.0, math.pi / 2), (90.0, 0.0), (180.0, -math.pi / 2),
                                                  (-90.0, math.pi)])
def test_a_mission_heading_becomes_the_paper_yaw(heading_deg, psi_rad):
    assert abs(math.remainder(yaw_of_heading_deg(heading_deg) - psi_rad, 2 * math.pi)) < 1e-12
    assert math.isnan(yaw_of_heading_deg(math.nan))
