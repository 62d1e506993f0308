"""The autopilot's parameter table: PX4's names, each with a type, unit, range and default.

What a ground station reads and writes (PARAM_REQUEST_LIST / PARAM_SET, bridge/mavlink/
services.py does the wire encoding). Writable parameters change the autopilot's
behaviour at once (COM_OF_LOSS_T, COM_OBL_RC_ACT, ...); the read-only ones describe the
vehicle and the run.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from agents.attitude import AttitudeGains
from agents.nominal import NominalVehicle
from sim.vehicle import VehicleParams

# MAV_PARAM_TYPE values the PARAM table uses.
PARAM_TYPE_INT32 = 6
PARAM_TYPE_REAL32 = 9

MAV_TYPE_QUADROTOR = 2  # MAVLink's MAV_TYPE
SYS_AUTOSTART_GENERIC_QUADROTOR = 4001  # PX4's airframe id

# COM_OBL_RC_ACT values (PX4 commander params).
OBL_ACT_POSITION, OBL_ACT_ALTITUDE, OBL_ACT_MANUAL, OBL_ACT_RETURN = 0, 1, 2, 3
OBL_ACT_LAND, OBL_ACT_HOLD, OBL_ACT_TERMINATE, OBL_ACT_DISARM = 4, 5, 6, 7


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: name (<= 16 chars), type, unit, range, default, whether writable."""

    name: str
    param_type: int
    default: float
    min: float
    max: float
    unit: str
    description: str
    writable: bool = True


class ParamTable:
    """Ordered parameter table; indices are stable for the life of the process."""

    def __init__(self, specs: list[ParamSpec]) -> None:
        self.specs = list(specs)
        self._index = {s.name: i for i, s in enumerate(self.specs)}
        if len(self._index) != len(self.specs):
            raise ValueError("duplicate parameter names")
        for s in self.specs:
            if len(s.name) > 16:
                raise ValueError(f"parameter name {s.name} is longer than 16 characters")
            if not s.min <= s.default <= s.max:
                raise ValueError(f"parameter {s.name} default {s.default} outside [{s.min}, {s.max}]")
        self._values = [float(s.default) for s in self.specs]

    def __len__(self) -> int:
        return len(self.specs)

    def __getitem__(self, name: str) -> float:
        return self._values[self._index[name]]

    def index_of(self, name: str) -> int | None:
        return self._index.get(name)

    def entry(self, index: int) -> tuple[ParamSpec, float]:
        return self.specs[index], self._values[index]

    def set(self, name: str, value: float) -> str | None:
        """Write a value; returns None on success, else why it was refused (value unchanged)."""
        i = self._index.get(name)
        if i is None:
            return f"unknown parameter {name!r}"
        s = self.specs[i]
        if not s.writable:
            return f"parameter {name} is read-only"
        if not math.isfinite(value):
            return f"parameter {name}: value {value} is not finite"
        if s.param_type == PARAM_TYPE_INT32 and value != int(value):
            return f"parameter {name} is an integer, got {value}"
        if not s.min <= value <= s.max:
            return f"parameter {name}: {value} outside [{s.min:g}, {s.max:g}]"
        self._values[i] = float(value) if s.param_type != PARAM_TYPE_INT32 else float(int(value))
        return None


def position_control_param_specs() -> list[ParamSpec]:
    """PX4's multicopter position controller parameters (mc_pos_control_params.c, v1.14: names,
    defaults, ranges and units), read by sim/position_control.py at every outer tick."""
    f = PARAM_TYPE_REAL32
    return [
        ParamSpec("MPC_XY_P", f, 0.95, 0.0, 2.0, "1/s", "horizontal position gain"),
        ParamSpec("MPC_Z_P", f, 1.0, 0.1, 1.5, "1/s", "vertical position gain"),
        ParamSpec("MPC_XY_VEL_P_ACC", f, 1.8, 1.2, 5.0, "m/s^2/(m/s)", "horizontal velocity P gain"),
        ParamSpec("MPC_XY_VEL_I_ACC", f, 0.4, 0.0, 60.0, "1/s^2", "horizontal velocity I gain"),
        ParamSpec("MPC_XY_VEL_D_ACC", f, 0.2, 0.1, 2.0, "m/s^2/(m/s^2)", "horizontal velocity D gain"),
        ParamSpec("MPC_Z_VEL_P_ACC", f, 4.0, 2.0, 15.0, "m/s^2/(m/s)", "vertical velocity P gain"),
        ParamSpec("MPC_Z_VEL_I_ACC", f, 2.0, 0.2, 3.0, "1/s^2", "vertical velocity I gain"),
        ParamSpec("MPC_Z_VEL_D_ACC", f, 0.0, 0.0, 2.0, "m/s^2/(m/s^2)", "vertical velocity D gain"),
        ParamSpec("MPC_XY_VEL_MAX", f, 12.0, 0.0, 20.0, "m/s", "horizontal speed limit"),
        ParamSpec("MPC_Z_VEL_MAX_UP", f, 3.0, 0.5, 8.0, "m/s", "climb speed limit"),
        ParamSpec("MPC_Z_VEL_MAX_DN", f, 1.5, 0.5, 4.0, "m/s", "descent speed limit"),
        ParamSpec("MPC_ACC_HOR", f, 3.0, 2.0, 15.0, "m/s^2",
                  "horizontal acceleration of PX4's auto trajectories (offboard setpoints bypass them)"),
        ParamSpec("MPC_THR_MIN", f, 0.12, 0.05, 1.0, "norm", "minimum collective thrust in flight"),
        ParamSpec("MPC_THR_MAX", f, 1.0, 0.0, 1.0, "norm", "maximum collective thrust"),
    ]


def navigator_param_specs() -> list[ParamSpec]:
    """PX4's navigator parameters the mission, return and go-to flights read (sim/navigation.py;
    navigator_params.yaml, rtl_params.yaml, mc_pos_control_params.c: names, defaults, units; PX4
    gives no maximum for some, these keep its older ones)."""
    f = PARAM_TYPE_REAL32
    return [
        ParamSpec("MPC_XY_CRUISE", f, 5.0, 3.0, 20.0, "m/s",
                  "horizontal cruise speed of AUTO.MISSION, AUTO.RTL and go-to (at most MPC_XY_VEL_MAX)"),
        ParamSpec("NAV_ACC_RAD", f, 10.0, 0.05, 200.0, "m",
                  "waypoint acceptance radius (horizontal), unless the item gives one"),
        ParamSpec("NAV_MC_ALT_RAD", f, 0.8, 0.05, 200.0, "m", "waypoint altitude acceptance radius"),
        ParamSpec("RTL_RETURN_ALT", f, 60.0, 0.0, 150.0, "m",
                  "AUTO.RTL return altitude above home (climbs to it unless higher)"),
        ParamSpec("RTL_DESCEND_ALT", f, 30.0, 0.0, 100.0, "m",
                  "AUTO.RTL loiter altitude above home after the return, before landing"),
        ParamSpec("RTL_LAND_DELAY", f, 0.0, -1.0, 300.0, "s",
                  "AUTO.RTL wait at RTL_DESCEND_ALT before landing (negative: hover, no landing)"),
    ]


def default_param_specs(params: VehicleParams, gains: AttitudeGains, thrust_full_scale_n: float,
                        inner_rate_hz: float, outer_rate_hz: float, sys_id: int,
                        model: NominalVehicle | None = None) -> list[ParamSpec]:
    """The table; VEH_* describe the plant ``params`` (the vehicle simulated), MPC_THR_HOVER the
    hover thrust the autopilot believes in (its ``model``'s weight; the plant's without one)."""
    f, i = PARAM_TYPE_REAL32, PARAM_TYPE_INT32
    hover = min((model.weight_n if model is not None else params.weight_n) / thrust_full_scale_n, 1.0)
    ro = dict(writable=False)
    return [
        ParamSpec("COM_OF_LOSS_T", f, 1.0, 0.0, 60.0, "s", "offboard setpoint loss timeout (sim time)"),
        ParamSpec("COM_OBL_RC_ACT", i, OBL_ACT_LAND, 0, 7, "",
                  "offboard loss action: 0 position,1 altitude,2 manual (all: hold here),"
                  " 3 return (AUTO.RTL), 4 land, 5 hold, 6 terminate, 7 disarm"),
        ParamSpec("COM_FAIL_ACT_T", f, 5.0, 0.0, 25.0, "s", "hold this long before the failsafe action"),
        ParamSpec("MPC_THR_HOVER", f, hover, 0.0, 1.0, "norm", "hover thrust = m g / T_max (derived)", **ro),
        ParamSpec("MPC_LAND_SPEED", f, 0.7, 0.1, 5.0, "m/s", "descent speed in AUTO.LAND"),
        ParamSpec("MPC_TILTMAX_AIR", f, 35.0, 20.0, 89.0, "deg", "tilt limit of the hold/land law and the position controller"),
        *position_control_param_specs(),
        # The land detector and the commander's auto-disarm (sim/land_detector.py, sim/modes.py).
        ParamSpec("COM_DISARM_LAND", f, 2.0, -1.0, 20.0, "s",
                  "disarm this long after landing (PX4's COM_DISARM_LAND; negative: never)"),
        ParamSpec("MIS_TAKEOFF_ALT", f, 2.5, 0.0, 100.0, "m", "takeoff climb above the arming altitude"),
        *navigator_param_specs(),
        ParamSpec("MAV_SYS_ID", i, sys_id, 1, 255, "", "MAVLink system id", **ro),
        ParamSpec("MAV_TYPE", i, MAV_TYPE_QUADROTOR, 0, 255, "", "MAV_TYPE_QUADROTOR", **ro),
        ParamSpec("SYS_AUTOSTART", i, SYS_AUTOSTART_GENERIC_QUADROTOR, 0, 9999999, "", "airframe (generic quadrotor)", **ro),
        ParamSpec("SIM_INNER_HZ", f, inner_rate_hz, 1.0, 1e5, "Hz", "inner loop rate", **ro),
        ParamSpec("SIM_OUTER_HZ", f, outer_rate_hz, 1.0, 1e5, "Hz", "outer (setpoint) rate", **ro),
        ParamSpec("VEH_T_MAX", f, thrust_full_scale_n, 0.0, 1e6, "N", "thrust of normalized 1.0", **ro),
        ParamSpec("VEH_MASS", f, params.mass_kg, 0.0, 1e6, "kg", "m", **ro),
        ParamSpec("VEH_GRAVITY", f, params.gravity_mps2, 0.0, 100.0, "m/s^2", "g", **ro),
        ParamSpec("VEH_J_THETA", f, params.inertia_theta_kgm2, 0.0, 1e6, "kg m^2", "J_theta", **ro),
        ParamSpec("VEH_J_PSI", f, params.inertia_psi_kgm2, 0.0, 1e6, "kg m^2", "J_psi", **ro),
        ParamSpec("VEH_J_PHI", f, params.inertia_phi_kgm2, 0.0, 1e6, "kg m^2", "J_phi", **ro),
        ParamSpec("VEH_KX", f, params.drag_x_kgps, 0.0, 1e6, "kg/s", "k_x", **ro),
        ParamSpec("VEH_KY", f, params.drag_y_kgps, 0.0, 1e6, "kg/s", "k_y", **ro),
        ParamSpec("VEH_KZ", f, params.drag_z_kgps, 0.0, 1e6, "kg/s", "k_z", **ro),
        ParamSpec("VEH_K_THETA", f, params.damping_theta_kgmps, 0.0, 1e6, "kg m/s", "k_theta", **ro),
        ParamSpec("VEH_K_PSI", f, params.damping_psi_kgm2ps, 0.0, 1e6, "kg m^2/s", "k_psi", **ro),
        ParamSpec("VEH_K_PHI", f, params.damping_phi_kgmps, 0.0, 1e6, "kg m/s", "k_phi", **ro),
        ParamSpec("VEH_L_THETA", f, params.arm_theta_m, 0.0, 1e6, "m", "l_theta", **ro),
        ParamSpec("VEH_L_PHI", f, params.arm_phi_m, 0.0, 1e6, "m", "l_phi", **ro),
        ParamSpec("ATT_K3", f, gains.k3, 0.0, 1e6, "", "k_3 of (36)-(38)", **ro),
        ParamSpec("ATT_K4", f, gains.k4, 0.0, 1e6, "", "k_4 of (36)-(38)", **ro),
        ParamSpec("ATT_ALPHA3", f, gains.alpha3, 0.0, 1.0, "", "alpha_3 of (36)-(38)", **ro),
    ]
