"""The hold, takeoff and landing law (sim/hold_land.py)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim.hold_land import TAKEOFF_DONE_M, HoldLandControl
from sim.modes import Mode
from sim.vehicle import VehicleParams, VehicleState

PARAMS = VehicleParams()


def test_takeoff_reference_is_above_where_the_mode_was_entered():
    hl = HoldLandControl((0.0, 0.0, 0.0), 0.0)
    s = VehicleState(p_enu_m=np.array([1.0, 2.0, 3.0]), att_rad=np.array([0.0, 0.7, 0.0]))
    hl.enter(Mode.TAKEOFF, s, 2.5)
    assert hl.p_ref_enu_m.tolist() == [1.0, 2.0, 5.5] and hl.yaw_ref_rad == 0.7
    assert hl.takeoff_reached(5.5 - TAKEOFF_DONE_M / 2) and not hl.takeoff_reached(5.5 - 1.5 * TAKEOFF_DONE_M)
    hl.enter(Mode.HOLD, s, 2.5)
    assert hl.p_ref_enu_m.tolist() == [1.0, 2.0, 3.0]


def test_hold_law_hovers_at_its_reference_and_tilts_towards_an_offset():
    model = PARAMS.nominal()
    hl = HoldLandControl((0.0, 0.0, 10.0), math.pi / 2)
    att, thrust = hl.attitude_command(Mode.HOLD, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0, model, 0.7, 35.0, 1e3)
    assert thrust == pytest.approx(model.mass_kg * model.gravity_mps2) and att[1] == math.pi / 2
    assert att[0] == pytest.approx(0.0, abs=1e-12) and att[2] == pytest.approx(0.0, abs=1e-12)
    far, thrust = hl.attitude_command(Mode.HOLD, -100.0, 0.0, 10.0, 0.0, 0.0, 0.0, model, 0.7, 35.0, 1e3)
    assert max(abs(far[0]), abs(far[2])) == pytest.approx(math.radians(35.0), rel=1e-6)  # tilt limited
    _, thrust_land = hl.attitude_command(Mode.LAND, 0.0, 0.0, 10.0, 0.0, 0.0, 0.0, model, 0.7, 35.0, 1e3)
    assert thrust_land < model.mass_kg * model.gravity_mps2  # starts down at the landing speed
    assert hl.attitude_command(Mode.HOLD, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, model, 0.7, 35.0, 1.0)[1] == 1.0  # T_max
