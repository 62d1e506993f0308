"""The land detector of one vehicle, modelled on PX4's MulticopterLandDetector
(src/modules/land_detector): the MAV_LANDED_STATE a ground station reads in EXTENDED_SYS_STATE,
from the vehicle's motion and thrust, never from its armed flag alone.

Pure: no clocks of its own; the autopilot core calls ``update`` once per outer tick with sim time.

The three stages, as PX4's (each must hold for a third of LNDMC_TRIG_TIME, in order; any
condition failing drops back at once):
- ground contact: close to the ground (within ``CLOSE_TO_GROUND_M`` of the ground level the
  autopilot knows: its ground plane, or its home without one), a descent commanded (AUTO.LAND),
  and no vertical movement (|v_z| < LNDMC_Z_VEL_MAX);
- maybe landed: ground contact, low thrust (at most MPC_THR_MIN + LNDMC_LOW_T_THR of the range up
  to MPC_THR_HOVER) and no horizontal movement (|v_xy| < LNDMC_XY_VEL_MAX);
- landed: maybe landed held on.
Disarmed, the vehicle is landed (PX4: a disarmed multicopter is on the ground). Landed, it stays
landed while maybe landed's thrust and motion hold: it is airborne again once its thrust is above
the low thrust, it climbs faster than LNDMC_Z_VEL_MAX, or it is farther than ``CLOSE_TO_GROUND_M``
above the ground (PX4's landed hysteresis falls the same way). Unlike PX4, whose controller idles
an armed vehicle on the ground until a takeoff, the hold law holds hover thrust, so a vehicle
armed on the ground in AUTO.LOITER reads IN_AIR; the auto-disarm asks for a landing first.

The MAV_LANDED_STATE (PX4's mavlink EXTENDED_SYS_STATE stream): landed -> ON_GROUND; in the air
in AUTO.LAND -> LANDING, in AUTO.TAKEOFF -> TAKEOFF, else IN_AIR. ``landed_since_s`` is when it
last became landed while armed: the commander disarms COM_DISARM_LAND after it (sim/modes.py).
"""
from __future__ import annotations

import enum
import math
from dataclasses import dataclass

# PX4's land detector parameters (land_detector_params_mc.c), their defaults.
LNDMC_TRIG_TIME_S = 1.0  # total time through the three stages
LNDMC_Z_VEL_MAX_MPS = 0.25  # vertical speed below which the vehicle does not move vertically
LNDMC_XY_VEL_MAX_MPS = 1.5  # horizontal speed allowed in the landed state
LNDMC_LOW_T_THR = 0.3  # low thrust: this fraction of the range MPC_THR_MIN..MPC_THR_HOVER above MPC_THR_MIN
STAGES = 3  # ground contact, maybe landed, landed: each a third of LNDMC_TRIG_TIME
CLOSE_TO_GROUND_M = 1.0  # PX4's "close to ground" distance (its dist_bottom check without a range finder)


class LandedState(enum.IntEnum):
    """MAVLink's MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass(frozen=True)
class LandInputs:
    """What one update reads: the reported vertical (ENU, up) and horizontal speeds (m/s), the
    height above the ground level (m; may be negative just after contact), the commanded thrust
    and the thrust limits (normalized), whether a descent is commanded (AUTO.LAND) and whether
    the vehicle climbs to a takeoff altitude (AUTO.TAKEOFF)."""

    armed: bool
    height_m: float
    vz_up_mps: float
    vxy_mps: float
    thrust_norm: float
    hover_thrust_norm: float
    min_thrust_norm: float
    descending: bool
    taking_off: bool = False


class LandDetector:
    """PX4's three-stage multicopter land detector over sim time (module docstring)."""

    def __init__(self, trig_time_s: float = LNDMC_TRIG_TIME_S) -> None:
        if not (trig_time_s > 0 and math.isfinite(trig_time_s)):
            raise ValueError(f"trig_time_s must be positive, got {trig_time_s}")
        self.stage_s = trig_time_s / STAGES
        self.landed = True  # powered up on the ground, disarmed
        self.ground_contact = False
        self.maybe_landed = False
        self.landed_since_s: float | None = None  # when it became landed while armed
        self._contact_since_s: float | None = None
        self._maybe_since_s: float | None = None
        self._taking_off = False
        self._descending = False

    @staticmethod
    def low_thrust_norm(hover_thrust_norm: float, min_thrust_norm: float) -> float:
        """The thrust at or below which the vehicle may be landed (PX4: LNDMC_LOW_T_THR)."""
        return min_thrust_norm + LNDMC_LOW_T_THR * max(hover_thrust_norm - min_thrust_norm, 0.0)

    def update(self, t_s: float, x: LandInputs) -> None:
        """One outer tick at sim time t_s."""
        self._taking_off, self._descending = x.taking_off, x.descending
        if not x.armed:
            self.landed, self.ground_contact, self.maybe_landed = True, False, False
            self._contact_since_s = self._maybe_since_s = self.landed_since_s = None
            return
        finite = all(math.isfinite(v) for v in (x.height_m, x.vz_up_mps, x.vxy_mps, x.thrust_norm))
        close = finite and x.height_m < CLOSE_TO_GROUND_M
        if self.landed:
            low = x.thrust_norm <= self.low_thrust_norm(x.hover_thrust_norm, x.min_thrust_norm)
            if not finite or not close or x.vz_up_mps > LNDMC_Z_VEL_MAX_MPS or not low:
                self.landed, self.landed_since_s = False, None  # airborne again
            elif self.landed_since_s is None:
                self.landed_since_s = t_s  # armed on the ground: landed from now
            if self.landed:
                return
        contact = close and x.descending and abs(x.vz_up_mps) < LNDMC_Z_VEL_MAX_MPS
        self._contact_since_s = _held_since(contact, self._contact_since_s, t_s)
        self.ground_contact = contact and t_s - self._contact_since_s >= self.stage_s - _EPS_S
        maybe = (self.ground_contact and x.vxy_mps < LNDMC_XY_VEL_MAX_MPS
                 and x.thrust_norm <= self.low_thrust_norm(x.hover_thrust_norm, x.min_thrust_norm))
        self._maybe_since_s = _held_since(maybe, self._maybe_since_s, t_s)
        self.maybe_landed = maybe and t_s - self._maybe_since_s >= self.stage_s - _EPS_S
        if self.maybe_landed and t_s - self._maybe_since_s >= 2 * self.stage_s - _EPS_S:
            self.landed, self.landed_since_s = True, t_s
            self.ground_contact = self.maybe_landed = False
            self._contact_since_s = self._maybe_since_s = None

    @property
    def state(self) -> LandedState:
        """The MAV_LANDED_STATE of EXTENDED_SYS_STATE, in the modes of the last update."""
        return self.state_in(self._descending, self._taking_off)

    def state_in(self, descending: bool, taking_off: bool) -> LandedState:
        """The MAV_LANDED_STATE with the mode now (AUTO.LAND: descending; AUTO.TAKEOFF)."""
        if self.landed:
            return LandedState.ON_GROUND
        if descending:
            return LandedState.LANDING
        if taking_off:
            return LandedState.TAKEOFF
        return LandedState.IN_AIR


_EPS_S = 1e-9  # a condition held exactly a stage long has held long enough


def _held_since(condition: bool, since_s: float | None, t_s: float) -> float | None:
    """When a condition that holds now began holding (None: it does not hold)."""
    if not condition:
        return None
    return t_s if since_s is None else since_s
