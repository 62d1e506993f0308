"""The simulated autopilot core of one vehicle: PX4-like modes around the inner loop.

Pure: no sockets, no clocks. Sim time is ``steps * dt_inner_s``; it moves only when the
shell calls ``step(n_inner)``, once per wall-clock tick in real-time mode, or one outer
period per accepted agent setpoint in lockstep mode (bridge/nodes/autopilot.py).

Reads: attitude setpoints (wire frames: quaternion NED->FRD, normalized thrust, FRD body
rates), mode and arm requests, parameter writes.
Publishes (by attributes the shell reads): the vehicle state (paper frames): ``state`` the
truth, ``measured_state`` what it reports (the truth plus its sensor errors, sim/sensors.py,
sample t / outer period), mode, armed flag, the active attitude target, rejection counters,
and human-readable events. The plant, its wind and its sensor model are built by sim/plant.py,
as the reference simulator builds them.

The core composes its parts: the modes and their transitions (sim/modes.py: arming, OFFBOARD
engagement, failsafes), the offboard setpoint checks and stream (sim/setpoints.py), the hold,
takeoff and landing law (sim/hold_land.py), the auto navigation (sim/navigation.py: mission,
return, reposition, home; a mixin, as is sim/modes.py's FlightModeView) and the parameter
table (sim/params.py). At each
outer tick the transitions run first, then the mode's controller sets the inner loop's target.

Life cycle (docs/design/processes.md):
- Disarmed: the plant is frozen at its state (not integrated); sim time still counts.
- Armed in AUTO.LOITER (hold) / AUTO.TAKEOFF / AUTO.LAND: sim/hold_land.py's setpoint, flown
  by the position controller (sim/position_control.py) at the outer rate, as offboard position
  setpoints are; MANUAL: hold_land.py's level law.
- Armed in AUTO.MISSION / AUTO.RTL, or repositioned in AUTO.LOITER (MAV_CMD_DO_REPOSITION): the
  auto navigation of sim/navigation.py (the mission executor sim/mission_flight.py, the return
  sim/rtl.py, the path of sim/goto.py) on the same position controller; home is set on arming.
- The ground: a land detector (sim/land_detector.py, PX4's MulticopterLandDetector) gives the
  landed state from the motion; COM_DISARM_LAND after touchdown disarms. The plant rests on the
  ground plane if there is one (sim/plant.py); without one, AUTO.LAND ends at home.
- OFFBOARD: the agent's latest accepted setpoint is applied at each outer tick: an attitude
  setpoint to the inner loop as it is, a position / velocity / acceleration one
  (SET_POSITION_TARGET_*) through the PX4-like position controller of sim/position_control.py
  (whichever kind came last is flown, as PX4's offboard_control_mode says). Armed in
  OFFBOARD (selected while disarmed once setpoints stream), offboard engages at once, with no
  hold transient: the first outer tick after arming applies the agent's setpoint, exactly as
  the reference simulator's step 0 does. One setpoint younger than COM_OF_LOSS_T allows OFFBOARD
  (PX4's rule); the stream and loss rules: sim/modes.py.
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from agents.attitude import AttitudeGains
from agents.differentiator import DifferentiatorParams
from agents.frames import body_rates_flu_from_euler_rates, quaternion_ned_frd_from_euler_wxyz
from agents.nominal import NominalVehicle
from sim.hold_land import HoldLandControl
from sim.ground import Ground
from sim.land_detector import LandedState
from sim.modes import FlightModes, FlightModeView, Mode
from sim.navigation import AutopilotNavigation
from sim.params import ParamTable, default_param_specs
from sim.plant import build_inner_loop, build_sensor
from sim.position_control import PositionController, PositionGains, PositionSetpoint, attitude_of_thrust
from sim.sensors import SensorNoise
from sim.setpoints import AttitudeTarget, SetpointStream
from sim.vehicle import PlantSpec, VehicleParams, VehicleState
from sim.wind import WindSpec

RATE_RATIO_TOLERANCE = 1e-9  # inner/outer rate ratios this close to a whole number are one


@dataclass(frozen=True)
class AutopilotConfig:
    """Everything the core needs; bridge/cli/autopilot.py builds it from a scenario."""

    params: VehicleParams  # the plant's truth
    initial: VehicleState
    gains: AttitudeGains
    diff: DifferentiatorParams
    inner_rate_hz: float
    outer_rate_hz: float
    thrust_full_scale_n: float  # thrust in N of normalized thrust 1.0 (T_max)
    sys_id: int = 1
    ground_z_enu_m: float | None = None  # optional ground plane (None: no ground)
    initial_mode: Mode = Mode.HOLD
    model: NominalVehicle | None = None  # the controllers' nominal vehicle (None: exactly the plant's)
    plant: PlantSpec = PlantSpec()  # the truth beyond (4)-(5): thrust-constant ratio, rotor lag, quadratic drag
    wind: WindSpec | None = None  # the air it flies in (None: still)
    sensor: SensorNoise = SensorNoise()  # errors of what it reports
    seed: int = 0  # of its turbulence and sensor noise, with its label
    label: int | None = None  # the vehicle's label (None: sys_id - 1)

    def __post_init__(self) -> None:
        if not (self.inner_rate_hz > 0 and self.outer_rate_hz > 0):
            raise ValueError("inner and outer rates must be positive")
        ratio = self.inner_rate_hz / self.outer_rate_hz
        if abs(ratio - round(ratio)) > RATE_RATIO_TOLERANCE or round(ratio) < 1:
            raise ValueError(f"inner rate {self.inner_rate_hz} Hz must be a multiple of outer rate "
                             f"{self.outer_rate_hz} Hz")
        if not (self.thrust_full_scale_n > 0 and math.isfinite(self.thrust_full_scale_n)):
            raise ValueError(f"thrust full scale must be positive, got {self.thrust_full_scale_n}")


class Autopilot(FlightModeView, AutopilotNavigation):
    """One vehicle's autopilot: the inner loop, its sensors and parameters, the modes, the
    offboard setpoints, the hold/land law and the auto navigation, stepped in sim time."""

    def __init__(self, config: AutopilotConfig) -> None:
        c = config
        self.config = c
        self.dt_s = 1.0 / c.inner_rate_hz
        self.steps_per_outer = int(round(c.inner_rate_hz / c.outer_rate_hz))
        label = c.sys_id - 1 if c.label is None else c.label
        self.inner = build_inner_loop(c.params, c.model or c.params.nominal(), c.plant, c.wind, c.seed, label,
                                      c.gains, c.diff, c.initial, c.inner_rate_hz, c.outer_rate_hz)
        self.sensor = build_sensor(c.sensor, c.seed, label, c.outer_rate_hz)
        self.params = ParamTable(default_param_specs(c.params, c.gains, c.thrust_full_scale_n,
                                                     c.inner_rate_hz, c.outer_rate_hz, c.sys_id, self.inner.model))
        self.steps = 0  # sim time = steps * dt_s, frozen or not
        self._resets = 0
        self._state_key = None
        self._state_cache: VehicleState | None = None
        self._measured_key = None
        self._measured_cache: VehicleState | None = None
        self.rejected: Counter[str] = Counter()
        self.target: AttitudeTarget | None = None  # what the inner loop holds while armed
        self.setpoints = SetpointStream(c.thrust_full_scale_n, self.params["MPC_THR_HOVER"])
        self.hold = HoldLandControl(c.initial.p_enu_m, c.initial.att_rad[1])
        self.position_control = PositionController(self.inner.model.gravity_mps2)
        self.position_target: PositionSetpoint | None = None  # the last accepted position target
        self.offboard_kind: str | None = None  # "attitude" or "position": the last accepted kind
        self.ground = Ground(c.ground_z_enu_m, c.initial.p_enu_m[2])  # sim/ground.py
        self._takeoff_z_enu_m: float | None = None  # the altitude of a MAV_CMD_NAV_TAKEOFF being entered
        self._init_navigation(c.initial.p_enu_m)  # sim/navigation.py: mission, return, go-to, home
        self.modes = FlightModes(c.initial_mode, self.setpoints, self.params, clock=lambda: self.t_s,
                                 on_enter=self._enter_mode, on_disarm=self._disarmed,
                                 mode_refusal=self._navigation_refusal)

    # --- clock and state ---------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self.steps * self.dt_s

    @property
    def time_boot_ms(self) -> int:
        return int(round(self.t_s * 1000.0))

    @property
    def state(self) -> VehicleState:
        """The vehicle state (paper frames), cached until the plant moves."""
        key = (self.inner.steps, self._resets)
        if self._state_key != key:
            self._state_cache, self._state_key = self.inner.state, key
        return self._state_cache

    @property
    def sensor_sample(self) -> int:
        """The index of the sensor sample now: the outer step of sim time."""
        return self.steps // self.steps_per_outer

    @property
    def measured_state(self) -> VehicleState:
        """What the autopilot reports (and its hold law flies by): the true state with the
        position, velocity and attitude errors of the current sensor sample; the truth itself
        without sensor noise. A function of the plant's state and the sample index only (cached)."""
        if self.sensor is None:
            return self.state
        key = (self.inner.steps, self._resets, self.sensor_sample)
        if self._measured_key != key:
            m = self.inner.state_vector.copy()
            m[0:9] += self.sensor.error(self.sensor_sample)  # the same sums, element by element
            self._measured_cache = VehicleState.of_vector(m)
            self._measured_key = key
        return self._measured_cache

    def body_rates_flu_radps(self) -> np.ndarray:
        s = self.state
        return body_rates_flu_from_euler_rates(s.att_rad, s.att_rate_radps)

    # --- the ground's verdict (sim/land_detector.py) -----------------------------------------
    @property
    def landed(self) -> bool:
        """The land detector's verdict (disarmed: landed)."""
        return self.ground.detector.landed

    @property
    def landed_state(self) -> LandedState:
        """MAV_LANDED_STATE for EXTENDED_SYS_STATE (sim/land_detector.py)."""
        if not self.armed:
            return LandedState.ON_GROUND
        mode = self._ground_mode
        return self.ground.detector.state_in(mode is Mode.LAND, mode is Mode.TAKEOFF)

    # --- inputs ------------------------------------------------------------------------------
    def reject(self, reason: str) -> None:
        """Count a rejected input under a short reason key (the shell also calls this)."""
        self.rejected[reason] += 1

    @property
    def accepted_setpoints(self) -> int:
        return self.setpoints.accepted

    @property
    def offboard_setpoint(self) -> tuple[tuple[float, float, float, float], float] | None:
        """The last accepted wire setpoint (q_ned_frd, normalized thrust), for ATTITUDE_TARGET;
        flying a position target, the position controller's attitude target (as PX4 reports its
        vehicle_attitude_setpoint)."""
        if self.offboard_kind == "position" and self.target is not None:
            t = self.target
            return quaternion_ned_frd_from_euler_wxyz(t.att_rad), t.thrust_n / self.config.thrust_full_scale_n
        sp = self.setpoints
        return None if sp.q_ned_frd is None else (sp.q_ned_frd, sp.thrust_norm)

    def offer_attitude_setpoint(self, q_ned_frd=None, thrust_norm: float | None = None,
                                body_rate_frd_radps=None) -> str | None:
        """Check and keep an attitude setpoint (wire frames; sim/setpoints.py says which are
        refused). Returns None if accepted, else the reason (counted; nothing else changes)."""
        why = self.setpoints.offer(q_ned_frd, thrust_norm, body_rate_frd_radps, self.t_s,
                                   self.params["COM_OF_LOSS_T"], self.inner.controller.target)
        if why is not None:
            self.reject(why)
        else:
            self.offboard_kind = "attitude"
        return why

    def offer_position_setpoint(self, sp: PositionSetpoint) -> str | None:
        """Check (PX4's _inputValid) and keep a position / velocity / acceleration setpoint
        (ENU; the MAVLink frames are resolved by bridge/mavlink/position_target.py). None if
        accepted, else the reason (counted; nothing else changes)."""
        why = sp.refusal()
        if why is not None:
            why = f"position target: {why}"
            self.reject(why)
            return why
        if self.offboard_kind != "position":
            self.position_control.reset(float(self.measured_state.att_rad[1]))
        self.position_target = sp
        self.offboard_kind = "position"
        self.setpoints.note(self.t_s, self.params["COM_OF_LOSS_T"])
        return None

    def arm(self) -> str | None:
        """Arm (None: done, else why refused); home is set where it arms, as PX4's commander does."""
        if self.armed:
            return None
        home = self.home_enu_m
        self._set_home()
        why = self.modes.arm()
        if why is not None:
            self._home_enu_m = home
        return why

    def request_takeoff(self, z_enu_m: float | None = None) -> str | None:
        """MAV_CMD_NAV_TAKEOFF: AUTO.TAKEOFF, climbing MIS_TAKEOFF_ALT (z_enu_m None) or up to
        the ENU altitude z_enu_m (m). None if done, else why refused."""
        if z_enu_m is not None and not math.isfinite(z_enu_m):
            return f"takeoff altitude {z_enu_m} is not finite"
        self._takeoff_z_enu_m = z_enu_m
        try:
            return self.request_mode(Mode.TAKEOFF)
        finally:
            self._takeoff_z_enu_m = None

    def _enter_mode(self, mode: Mode) -> None:
        s = self.measured_state
        self.hold.enter(mode, s, self.params["MIS_TAKEOFF_ALT"], self._takeoff_z_enu_m)
        self.position_control.reset(float(s.att_rad[1]))
        self.ground.enter(mode, float(self.inner.x[2]))
        self._enter_navigation(mode, s.p_enu_m.tolist())

    def _disarmed(self) -> None:
        self.target = None

    # --- time ------------------------------------------------------------------------------
    def step(self, n_inner: int) -> None:
        """Advance sim time by n inner steps; the mode logic runs at every outer boundary.

        Disarmed, the plant is not integrated (frozen). Lockstep calls this with exactly
        steps_per_outer from an outer boundary: tick (apply the setpoint), then advance.
        """
        if n_inner < 0:
            raise ValueError("cannot step backwards")
        remaining = int(n_inner)
        n_out = self.steps_per_outer
        while remaining > 0:
            phase = self.steps % n_out
            if phase == 0:
                self._outer_tick()
            n = min(remaining, n_out - phase)
            if self.armed:
                self.inner.advance(n)
                self._ground_contact()
            self.steps += n
            remaining -= n

    def _outer_tick(self) -> None:
        """The transitions, then the controller of the mode the vehicle is left in."""
        modes = self.modes
        modes.outer_tick(self.t_s)
        self._detect_landing()
        if not modes.armed:
            return
        if modes.mode is Mode.OFFBOARD and self.offboard_kind == "position":
            self._fly_position(self.position_target)
        elif modes.mode is Mode.OFFBOARD:
            sp = self.setpoints.target
            self.target = sp
            self.inner.set_attitude_target(sp.att_rad, sp.thrust_n, sp.rate_ff_radps)
        elif self._navigation_flies(modes.mode):
            self._fly_navigation()
        else:
            self._fly_hold_land()

    def _fly_position(self, sp: PositionSetpoint, thrust_cap_n: float = math.inf) -> None:
        """An offboard position / velocity / acceleration setpoint, by the position controller
        (sim/position_control.py, PX4's MPC_* parameters), flown by the reported state; the
        thrust at most ``thrust_cap_n`` (a landing spooled down on ground contact)."""
        m = self.measured_state
        dt = 1.0 / self.config.outer_rate_hz
        pc = self.position_control
        thr = pc.thrust_vector(sp, m.p_enu_m.tolist(), m.v_enu_mps.tolist(), PositionGains.from_params(self.params), dt)
        att_cmd, thrust = attitude_of_thrust(thr, pc.yaw(sp, dt), self.config.thrust_full_scale_n,
                                             self.inner.model.mass_kg)
        thrust = min(thrust, thrust_cap_n)
        att = self.inner.set_attitude_target(att_cmd, thrust)
        self.target = AttitudeTarget((float(att[0]), float(att[1]), float(att[2])), thrust, None)

    def _fly_hold_land(self) -> None:
        """Hold / takeoff / land on the position controller, manual by its level law
        (sim/hold_land.py), flown by the reported state."""
        p = self.params
        sp = self.hold.position_setpoint(self.mode, p["MPC_LAND_SPEED"])
        if sp is not None:
            # PX4 spools a landing down on ground contact: at most MPC_THR_MIN
            cap_n = p["MPC_THR_MIN"] * self.config.thrust_full_scale_n if self.ground.touching(self.mode) else math.inf
            self._fly_position(sp, cap_n)
            if self.mode is Mode.TAKEOFF and self.hold.takeoff_reached(self.measured_state.p_enu_m[2]):
                self.modes.set_mode(Mode.HOLD, "takeoff altitude reached")
            return
        if self.sensor is None:
            px, py, pz, vx, vy, vz = self.inner.x[0:6]
        else:
            m = self.measured_state
            (px, py, pz), (vx, vy, vz) = m.p_enu_m.tolist(), m.v_enu_mps.tolist()
        p = self.params
        att_cmd, thrust = self.hold.attitude_command(self.mode, px, py, pz, vx, vy, vz, self.inner.model,
                                                     p["MPC_LAND_SPEED"], p["MPC_TILTMAX_AIR"],
                                                     self.config.thrust_full_scale_n)
        att = self.inner.set_attitude_target(att_cmd, thrust)
        self.target = AttitudeTarget((float(att[0]), float(att[1]), float(att[2])), thrust, None)
        if self.mode is Mode.TAKEOFF and self.hold.takeoff_reached(pz):
            self.modes.set_mode(Mode.HOLD, "takeoff altitude reached")

    # --- the ground and the land detector (sim/ground.py) -----------------------------------
    def _ground_contact(self) -> None:
        rested = self.ground.rest(self.inner.x, self._ground_mode)
        if rested is not None:
            self.inner.reset(rested)
            self._resets += 1

    def _detect_landing(self) -> None:
        """The land detector's outer tick, then the commander's hooks (auto-disarm)."""
        m = self.measured_state if self.sensor is not None else None
        p_z = float(self.inner.x[2]) if m is None else float(m.p_enu_m[2])
        v = [float(c) for c in self.inner.x[3:6]] if m is None else m.v_enu_mps.tolist()
        thrust = self.target.thrust_n / self.config.thrust_full_scale_n if self.target is not None else 0.0
        p = self.params
        self.ground.detect(self.t_s, self._ground_mode, self.armed, p_z, v, thrust, p["MPC_THR_HOVER"], p["MPC_THR_MIN"])
        self.modes.land_detected(self.ground.detector.landed, self.ground.detector.landed_since_s, self.t_s)
