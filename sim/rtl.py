"""AUTO.RTL: return to launch, modelled on PX4's navigator (src/modules/navigator/rtl.cpp,
rtl_direct.cpp, RTL_TYPE 0: straight to home).

Pure: the autopilot core (sim/navigation.py) calls ``step`` at each outer tick in AUTO.RTL and
flies the setpoint it returns on the position controller (sim/goto.py's go-to law).

The phases, as PX4's for a multicopter:
- climb: at the x, y where it started, to the return altitude: RTL_RETURN_ALT above home, or
  the current altitude if higher (done within NAV_MC_ALT_RAD);
- return: to home's x, y at the return altitude and the cruise speed (MPC_XY_CRUISE; done
  within NAV_ACC_RAD);
- descend: over home to the loiter altitude, RTL_DESCEND_ALT above home or the return altitude
  if lower (done within NAV_MC_ALT_RAD);
- loiter: RTL_LAND_DELAY s there (negative: hover there, never land);
- land: down at MPC_LAND_SPEED over home until the land detector says landed; the commander
  then disarms after COM_DISARM_LAND.
Entered while landed, it stays landed (PX4: "RTL: landed", no climb). PX4's return cone
(RTL_CONE_ANG, a lower return altitude near home) is not modelled: the return altitude is
RTL_RETURN_ALT's, as with RTL_CONE_ANG 0.
"""
from __future__ import annotations

import enum
from typing import Mapping

from sim.goto import cruise_speed_mps, horizontal_distance_m
from sim.mission_flight import TIME_TOLERANCE_S, NavStep


class RtlPhase(enum.Enum):
    CLIMB = "climb"
    RETURN = "return"
    DESCEND = "descend"
    LOITER = "loiter"
    LAND = "land"
    LANDED = "landed"


class ReturnToLaunch:
    """One return: its phase, altitudes (m, ENU z) and the time the loiter began."""

    def __init__(self) -> None:
        self.phase = RtlPhase.LANDED
        self.home_enu_m = (0.0, 0.0, 0.0)
        self.return_z_enu_m = 0.0
        self.loiter_z_enu_m = 0.0
        self._start_xy = (0.0, 0.0)
        self._loiter_since_s: float | None = None

    def enter(self, p_enu_m, home_enu_m, landed: bool, params: Mapping[str, float]) -> None:
        """AUTO.RTL is entered at ``p_enu_m`` with home at ``home_enu_m`` (m, ENU)."""
        self.home_enu_m = tuple(float(c) for c in home_enu_m)
        px, py, pz = (float(c) for c in p_enu_m)
        self._start_xy = (px, py)
        home_z = self.home_enu_m[2]
        self.return_z_enu_m = max(pz, home_z + params["RTL_RETURN_ALT"])
        self.loiter_z_enu_m = min(home_z + params["RTL_DESCEND_ALT"], self.return_z_enu_m)
        self._loiter_since_s = None
        self.phase = RtlPhase.LANDED if landed else RtlPhase.CLIMB

    def step(self, t_s: float, p_enu_m, landed: bool, params: Mapping[str, float]) -> NavStep:
        """One outer tick of AUTO.RTL at sim time ``t_s`` and the reported position (m, ENU)."""
        hx, hy, hz = self.home_enu_m
        pz = float(p_enu_m[2])
        alt_radius = params["NAV_MC_ALT_RAD"]
        if self.phase is RtlPhase.CLIMB and pz >= self.return_z_enu_m - alt_radius:
            self.phase = RtlPhase.RETURN
        if self.phase is RtlPhase.RETURN and horizontal_distance_m((hx, hy), p_enu_m) <= params["NAV_ACC_RAD"]:
            self.phase = RtlPhase.DESCEND
        if self.phase is RtlPhase.DESCEND and abs(pz - self.loiter_z_enu_m) <= alt_radius:
            self.phase, self._loiter_since_s = RtlPhase.LOITER, t_s
        delay_s = params["RTL_LAND_DELAY"]
        if (self.phase is RtlPhase.LOITER and delay_s >= 0.0
                and t_s - self._loiter_since_s >= delay_s - TIME_TOLERANCE_S):
            self.phase = RtlPhase.LAND
        if self.phase is RtlPhase.LAND and landed:
            self.phase = RtlPhase.LANDED
        speed = cruise_speed_mps(params)
        if self.phase is RtlPhase.CLIMB:
            return NavStep((*self._start_xy, self.return_z_enu_m), speed)
        if self.phase is RtlPhase.RETURN:
            return NavStep((hx, hy, self.return_z_enu_m), speed)
        if self.phase in (RtlPhase.DESCEND, RtlPhase.LOITER):
            return NavStep((hx, hy, self.loiter_z_enu_m), speed)
        if self.phase is RtlPhase.LAND:
            return NavStep((hx, hy, hz), speed, landing=True)
        return NavStep((*self._start_xy, hz), speed, landing=True)
