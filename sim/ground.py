"""Where the ground is for one vehicle, its contact with it, and the land detector's inputs.

The ground is the scenario's ground plane (``ground_z_m``, or ``formation autopilot --ground-z``)
when there is one. Without one, a PX4 user flying one vehicle expects what PX4 SITL does, whose
ground is where the vehicle started: in AUTO.LAND the vehicle lands at its home altitude, or where
LAND began if that is lower (docs/design/processes.md, "The ground and landing"); outside AUTO.LAND
there is no ground, so offboard flight (and the paper's scenario, which starts below z = 0) is
unchanged. Pure: the autopilot core (sim/autopilot.py) steps it.
"""
from __future__ import annotations

import math

import numpy as np

from sim.land_detector import LandDetector, LandInputs
from sim.modes import Mode
from sim.plant import rest_on_ground
from sim.vehicle import VehicleState


class Ground:
    """One vehicle's ground. ``plane_z_enu_m``: the ground plane's height (ENU z, m; None: no
    plane); ``home_z_enu_m``: where the vehicle started."""

    def __init__(self, plane_z_enu_m: float | None, home_z_enu_m: float) -> None:
        self.plane_z_enu_m = plane_z_enu_m
        self.home_z_enu_m = float(home_z_enu_m)
        self.land_level_z_enu_m: float | None = None  # without a plane: where AUTO.LAND ends
        self.detector = LandDetector()  # sim/land_detector.py: the landed state from the motion

    def level_z_enu_m(self, mode: Mode) -> float:
        """The ground the autopilot knows (ENU z, m): the plane; without one, in AUTO.LAND, the
        level the landing ends at; else home."""
        if self.plane_z_enu_m is not None:
            return self.plane_z_enu_m
        if mode is Mode.LAND and self.land_level_z_enu_m is not None:
            return self.land_level_z_enu_m
        return self.home_z_enu_m

    def enter(self, mode: Mode, z_enu_m: float) -> None:
        """A mode is entered at altitude ``z_enu_m``: AUTO.LAND without a plane lands at home, or
        here if lower."""
        if mode is Mode.LAND:
            self.land_level_z_enu_m = min(self.home_z_enu_m, float(z_enu_m))

    def rest(self, x: list[float], mode: Mode) -> VehicleState | None:
        """The plant's state ``x`` put on the ground if it went through it (sim/plant.py
        ``rest_on_ground``), as the state to reset the inner loop to; None: nothing to do."""
        if self.plane_z_enu_m is None and mode is not Mode.LAND:
            return None
        if rest_on_ground(x, self.level_z_enu_m(mode)):
            return VehicleState.from_array(np.array(x))
        return None

    def touching(self, mode: Mode) -> bool:
        """In AUTO.LAND and on the ground by the detector's first stage or later: PX4 then spools
        the landing down to MPC_THR_MIN."""
        d = self.detector
        return mode is Mode.LAND and (d.ground_contact or d.maybe_landed or d.landed)

    def detect(self, t_s: float, mode: Mode, armed: bool, p_z_enu_m: float, v_enu_mps, thrust_norm: float,
               hover_thrust_norm: float, min_thrust_norm: float) -> None:
        """The land detector's outer tick from the reported state and the commanded thrust."""
        vx, vy, vz = v_enu_mps
        self.detector.update(t_s, LandInputs(
            armed=armed, height_m=p_z_enu_m - self.level_z_enu_m(mode), vz_up_mps=vz, vxy_mps=math.hypot(vx, vy),
            thrust_norm=thrust_norm, hover_thrust_norm=hover_thrust_norm, min_thrust_norm=min_thrust_norm,
            descending=mode is Mode.LAND, taking_off=mode is Mode.TAKEOFF))
