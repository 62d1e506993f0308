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

Life cycle (DESIGN.md):
- Disarmed: the plant is frozen at its state (not integrated); sim time still counts.
- Armed in AUTO.LOITER (hold) / AUTO.TAKEOFF / AUTO.LAND / MANUAL: a simple position law
  of this module computes the attitude target at the outer rate.
- OFFBOARD: the agent's latest accepted setpoint is applied at each outer tick. As PX4
  does, OFFBOARD may be selected while disarmed once setpoints stream; arming then
  engages offboard at once, with no hold transient: the first outer tick after arming
  applies the agent's setpoint, exactly as the reference simulator's step 0 does. The sim
  time of every engagement is recorded (``engaged_at_s`` is the first).
- OFFBOARD (and arming in it) needs a setpoint stream: min_stream_setpoints setpoints, no
  gap over COM_OF_LOSS_T, for min_stream_s of sim time (PX4 v1.14+: > 1 s). Lockstep uses
  min_stream_s = 0, since its clock is frozen until engagement.
- Offboard loss: no accepted setpoint for COM_OF_LOSS_T seconds of sim time -> failsafe:
  hold at once, then after COM_FAIL_ACT_T the COM_OBL_RC_ACT action (default land).
  Selecting a mode during the delay cancels the pending action, as PX4 lets a pilot do.

PX4's custom_mode: main mode << 16 | sub mode << 24 (px4_custom_mode.h).
"""
from __future__ import annotations

import enum
import math
from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

from agents.attitude import AttitudeGains
from agents.differentiator import DifferentiatorParams
from agents.frames import (body_rates_flu_from_euler_rates, euler_from_quaternion_ned_frd_xyz,
                           euler_rates_from_body_rates_flu, rates_flu_from_frd)
from agents.nominal import NominalVehicle
from agents.thrust_attitude import desired_thrust_attitude_xyz, limit_command_xyz
from sim.params import OBL_ACT_LAND, OBL_ACT_DISARM, OBL_ACT_RETURN, OBL_ACT_TERMINATE, ParamTable, default_param_specs
from sim.plant import build_inner_loop, build_sensor
from sim.sensors import SensorNoise
from sim.vehicle import PlantSpec, VehicleParams, VehicleState
from sim.wind import WindSpec

# px4_custom_mode.h
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO = 1, 2, 3, 4
PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD, PX4_MAIN_STABILIZED = 5, 6, 7
PX4_SUB_AUTO_READY, PX4_SUB_AUTO_TAKEOFF, PX4_SUB_AUTO_LOITER = 1, 2, 3
PX4_SUB_AUTO_MISSION, PX4_SUB_AUTO_RTL, PX4_SUB_AUTO_LAND = 4, 5, 6


class Mode(enum.Enum):
    """Supported PX4 navigation modes, valued (main mode, sub mode)."""

    MANUAL = (PX4_MAIN_MANUAL, 0)
    TAKEOFF = (PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF)
    HOLD = (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER)
    LAND = (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND)
    OFFBOARD = (PX4_MAIN_OFFBOARD, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @property
    def px4_name(self) -> str:
        return {"HOLD": "AUTO.LOITER", "LAND": "AUTO.LAND", "TAKEOFF": "AUTO.TAKEOFF"}.get(
            self.name, self.name)

    @classmethod
    def from_px4(cls, main: int, sub: int) -> "Mode | None":
        """The mode of a (main, sub) pair, or None if unsupported. OFFBOARD/MANUAL ignore sub."""
        for mode in cls:
            m, s = mode.value
            if m == main and (s == sub or m != PX4_MAIN_AUTO):
                return mode
        return None

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> "Mode | None":
        return cls.from_px4((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


# --- the core ------------------------------------------------------------------------------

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
    min_stream_setpoints: int = 10  # setpoints streamed before OFFBOARD is allowed ...
    min_stream_s: float = 1.0  # ... for at least this long in sim time (PX4: > 1 s); lockstep: 0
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
        if abs(ratio - round(ratio)) > 1e-9 or round(ratio) < 1:
            raise ValueError(f"inner rate {self.inner_rate_hz} Hz must be a multiple of outer rate "
                             f"{self.outer_rate_hz} Hz")
        if not (self.thrust_full_scale_n > 0 and math.isfinite(self.thrust_full_scale_n)):
            raise ValueError(f"thrust full scale must be positive, got {self.thrust_full_scale_n}")
        if self.min_stream_setpoints < 1:
            raise ValueError("min_stream_setpoints must be at least 1")
        if not (self.min_stream_s >= 0.0 and math.isfinite(self.min_stream_s)):
            raise ValueError(f"min_stream_s must be >= 0, got {self.min_stream_s}")


@dataclass(frozen=True)
class AttitudeTarget:
    """The target the inner loop holds: paper triple, thrust in N, optional Euler-rate FF."""

    att_rad: tuple[float, float, float]
    thrust_n: float
    rate_ff_radps: tuple[float, float, float] | None


# Position-law gains of the hold/land/takeoff behaviour (1/s^2 and 1/s); the attitude loop
# (36)-(38) settles in a fraction of a second, so this outer loop is an order slower.
HOLD_KP_XY, HOLD_KD_XY = 1.0, 2.0
HOLD_KP_Z, HOLD_KD_Z = 1.5, 2.5
TAKEOFF_DONE_M = 0.1
LANDED_SPEED_MPS = 0.3


class Autopilot:
    """Modes, arming, offboard setpoints, failsafes and parameters around an InnerLoop."""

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
        self.mode = c.initial_mode
        self.armed = False
        self.landed = False
        self.engaged_at_s: float | None = None
        self.engagements: list[float] = []
        self.rejected: Counter[str] = Counter()
        self.accepted_setpoints = 0
        self.events: deque[tuple[float, str]] = deque(maxlen=1000)
        self.target: AttitudeTarget | None = None  # what the inner loop holds while armed
        # offboard stream
        self._sp: AttitudeTarget | None = None
        self._sp_q_ned_frd: tuple[float, float, float, float] | None = None
        self._sp_thrust_norm = 0.0
        self._sp_last_s = -math.inf
        self._stream_count = 0
        self._stream_since_s = math.inf
        # hold/land references
        self._p_ref = np.array(c.initial.p_enu_m, dtype=float)
        self._yaw_ref = float(c.initial.att_rad[1])
        # failsafe
        self.failsafe = False
        self.failsafe_since_s: float | None = None
        self._failsafe_action: int | None = None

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

    @property
    def custom_mode(self) -> int:
        return self.mode.custom_mode

    @property
    def offboard_setpoint(self) -> tuple[tuple[float, float, float, float], float] | None:
        """The last accepted wire setpoint (q_ned_frd, normalized thrust), for ATTITUDE_TARGET."""
        return None if self._sp_q_ned_frd is None else (self._sp_q_ned_frd, self._sp_thrust_norm)

    def _event(self, text: str) -> None:
        self.events.append((self.t_s, text))

    def drain_events(self) -> list[tuple[float, str]]:
        out = list(self.events)
        self.events.clear()
        return out

    def reject(self, reason: str) -> None:
        """Count a rejected input under a short reason key (the shell also calls this)."""
        self.rejected[reason] += 1

    # --- offboard setpoints --------------------------------------------------------------
    def stream_ok(self) -> bool:
        """Setpoints have streamed long enough and the latest is fresh (PX4's offboard signal)."""
        return (self._stream_count >= self.config.min_stream_setpoints
                and self.t_s - self._stream_since_s >= self.config.min_stream_s - 1e-9
                and self.t_s - self._sp_last_s <= self.params["COM_OF_LOSS_T"])

    def offer_attitude_setpoint(self, q_ned_frd=None, thrust_norm: float | None = None,
                                body_rate_frd_radps=None) -> str | None:
        """Validate and store an attitude setpoint (wire frames). Returns None if accepted,
        else the rejection reason (counted; nothing about the vehicle changes).

        q_ned_frd None: attitude ignored (keep the previous target attitude; thrust-only);
        thrust_norm None: thrust ignored (keep the previous thrust, hover if none);
        body_rate_frd_radps: optional feed-forward, converted to the paper's Euler rates.
        A rate-only setpoint (no attitude, rates given) is not supported: the inner loop is
        the attitude law (36)-(38).
        """
        reason = self._validate(q_ned_frd, thrust_norm, body_rate_frd_radps)
        if isinstance(reason, str):
            self.reject(reason)
            return reason
        att, q, thrust_n, tn, ff = reason
        self._sp = AttitudeTarget(att, thrust_n, ff)
        self._sp_q_ned_frd, self._sp_thrust_norm = q, tn
        t = self.t_s
        gap = t - self._sp_last_s
        if gap <= self.params["COM_OF_LOSS_T"]:
            self._stream_count += 1
        else:  # a new stream starts
            self._stream_count, self._stream_since_s = 1, t
        self._sp_last_s = t
        self.accepted_setpoints += 1
        return None

    def _validate(self, q_ned_frd, thrust_norm, w_frd):
        prev = self._sp
        if q_ned_frd is None:
            if w_frd is not None:
                return "rate-only setpoint unsupported"
            if prev is None:
                return "thrust-only setpoint before any attitude"
            att, q = prev.att_rad, self._sp_q_ned_frd
        else:
            # On every setpoint: map() and the tuple form of the decoding, not generators and
            # arrays (the same floats, the same checks in the same order).
            try:
                q = tuple(map(float, q_ned_frd))
            except (TypeError, ValueError):
                return "malformed quaternion"
            if len(q) != 4 or not all(map(math.isfinite, q)):
                return "non-finite quaternion"
            w, x, y, z = q
            norm = math.sqrt(sum((w * w, x * x, y * y, z * z)))
            if norm < 1e-6:
                return "zero quaternion"
            if abs(norm - 1.0) > 1e-3:
                return "non-unit quaternion"
            ref = prev.att_rad if prev is not None else self.inner.controller.target
            att = euler_from_quaternion_ned_frd_xyz(q, ref)
        if thrust_norm is None:
            tn = self._sp_thrust_norm if prev is not None else self.hover_thrust_norm
        else:
            tn = float(thrust_norm)
            if not math.isfinite(tn):
                return "non-finite thrust"
            if not 0.0 <= tn <= 1.0:
                return "thrust outside 0..1"
        ff = None
        if w_frd is not None:
            try:
                w = [float(v) for v in w_frd]
            except (TypeError, ValueError):
                return "malformed body rates"
            if len(w) != 3 or not all(math.isfinite(v) for v in w):
                return "non-finite body rates"
            if abs(math.cos(att[0])) < 1e-3:
                return "body-rate feed-forward at pitch +-90 deg"
            ff = tuple(float(v) for v in euler_rates_from_body_rates_flu(att, rates_flu_from_frd(w)))
        return att, q, tn * self.config.thrust_full_scale_n, tn, ff

    @property
    def hover_thrust_norm(self) -> float:
        return self.params["MPC_THR_HOVER"]

    # --- commands --------------------------------------------------------------------------
    def request_mode(self, mode: Mode) -> str | None:
        """Select a mode; None if done, else why refused (state unchanged)."""
        if mode is Mode.OFFBOARD and not self.stream_ok():
            why = ("offboard refused: no setpoint stream" if self._stream_count == 0 else
                   f"offboard refused: stream of {self._stream_count} setpoint(s) over "
                   f"{max(0.0, self.t_s - self._stream_since_s):.2f} s, need "
                   f"{self.config.min_stream_setpoints} over {self.config.min_stream_s:g} s")
            self._event(why)
            return why
        self._cancel_failsafe()
        self._set_mode(mode, "commanded")
        return None

    def arm(self) -> str | None:
        if self.armed:
            return None
        if self.mode is Mode.OFFBOARD and not self.stream_ok():
            why = "arming refused: OFFBOARD selected but no fresh setpoint stream"
            self._event(why)
            return why
        self.armed = True
        self.landed = False
        self._capture_hold()
        self._event(f"armed in {self.mode.px4_name}")
        if self.mode is Mode.OFFBOARD:
            self._engage()
        if self.mode is Mode.TAKEOFF:
            self._p_ref[2] = self.measured_state.p_enu_m[2] + self.params["MIS_TAKEOFF_ALT"]
        return None

    def disarm(self, reason: str = "commanded") -> None:
        if not self.armed:
            return
        self.armed = False
        self.target = None
        self._cancel_failsafe()
        self._event(f"disarmed ({reason}), vehicle frozen")

    def _engage(self) -> None:
        if self.engaged_at_s is None:
            self.engaged_at_s = self.t_s
        self.engagements.append(self.t_s)
        self._event(f"offboard engaged at sim time {self.t_s:.3f} s")

    def _set_mode(self, mode: Mode, why: str) -> None:
        if mode is self.mode:
            return
        old = self.mode
        self.mode = mode
        self._event(f"mode {old.px4_name} -> {mode.px4_name} ({why})")
        self._capture_hold()
        if mode is Mode.TAKEOFF:
            self._p_ref[2] = self.measured_state.p_enu_m[2] + self.params["MIS_TAKEOFF_ALT"]
        if mode is Mode.OFFBOARD and self.armed:
            self._engage()

    def _capture_hold(self) -> None:
        s = self.measured_state
        self._p_ref = np.array(s.p_enu_m, dtype=float)
        self._yaw_ref = float(s.att_rad[1])

    def _cancel_failsafe(self) -> None:
        if self.failsafe:
            self._event("failsafe cleared")
        self.failsafe = False
        self.failsafe_since_s = None
        self._failsafe_action = None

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
                if self.config.ground_z_enu_m is not None:
                    self._ground_contact()
            self.steps += n
            remaining -= n

    def _outer_tick(self) -> None:
        t = self.t_s
        loss_t = self.params["COM_OF_LOSS_T"]
        lost = t - self._sp_last_s > loss_t
        if not self.armed:
            if self.mode is Mode.OFFBOARD and lost:
                self._set_mode(Mode.HOLD, "offboard setpoints lost while disarmed")
            return
        if self.mode is Mode.OFFBOARD:
            if lost:
                self.failsafe = True
                self.failsafe_since_s = t
                self._failsafe_action = int(self.params["COM_OBL_RC_ACT"])
                self._set_mode(Mode.HOLD, f"failsafe: no offboard setpoint for {loss_t:g} s")
            else:
                sp = self._sp
                self.target = sp
                self.inner.set_attitude_target(sp.att_rad, sp.thrust_n, sp.rate_ff_radps)
                return
        if self.failsafe and self._failsafe_action is not None:
            if t - self.failsafe_since_s >= self.params["COM_FAIL_ACT_T"]:
                self._apply_failsafe_action(self._failsafe_action)
                if not self.armed:
                    return
        self._position_law()

    def _apply_failsafe_action(self, action: int) -> None:
        self._failsafe_action = None
        if action in (OBL_ACT_LAND, OBL_ACT_RETURN):
            self._set_mode(Mode.LAND, "failsafe action" + (" (return unsupported: land)"
                                                            if action == OBL_ACT_RETURN else ""))
        elif action in (OBL_ACT_TERMINATE, OBL_ACT_DISARM):
            self.disarm("failsafe action")
        else:
            self._event("failsafe action: hold")

    def _position_law(self) -> None:
        """Hold / takeoff / land / manual: acceleration command -> thrust vector -> attitude.

        Runs at every outer tick, so it is written in plain floats (no small numpy arrays). It
        flies by the reported state, as a real autopilot flies by its estimator.
        """
        if self.sensor is None:
            px, py, pz, vx, vy, vz = self.inner.x[0:6]
        else:
            m = self.measured_state
            (px, py, pz), (vx, vy, vz) = m.p_enu_m.tolist(), m.v_enu_mps.tolist()
        model = self.inner.model  # the controller's nominal vehicle
        g, m = model.gravity_mps2, model.mass_kg
        kx, ky, kz = model.drag_per_s
        if self.mode is Mode.MANUAL:  # no RC: sticks centred, level at hover thrust
            ax, ay, az = 0.0, 0.0, g
        else:
            rx, ry, rz = self._p_ref
            ax = HOLD_KP_XY * (rx - px) - HOLD_KD_XY * vx + kx * vx
            ay = HOLD_KP_XY * (ry - py) - HOLD_KD_XY * vy + ky * vy
            if self.mode is Mode.LAND:
                az = HOLD_KD_Z * (-self.params["MPC_LAND_SPEED"] - vz) + g
            else:
                az = HOLD_KP_Z * (rz - pz) - HOLD_KD_Z * vz + g
            az += kz * vz  # linear drag compensation of (4)
        # The thrust vector: vertical thrust at least 0.1 g, tilt within MPC_TILTMAX_AIR (the
        # realistic profile's limiting), then (34) in the yaw frame, as the agents do.
        ax, ay, az, _ = limit_command_xyz(ax, ay, az, math.inf, 0.1 * g,
                                          math.tan(math.radians(self.params["MPC_TILTMAX_AIR"])), True)
        psi = self._yaw_ref
        thrust, theta, _, phi = desired_thrust_attitude_xyz(ax, ay, az, psi, m, psi)
        thrust = min(thrust, self.config.thrust_full_scale_n)
        att = self.inner.set_attitude_target((theta, psi, phi), thrust)
        self.target = AttitudeTarget((float(att[0]), float(att[1]), float(att[2])), thrust, None)
        if self.mode is Mode.TAKEOFF and abs(self._p_ref[2] - pz) < TAKEOFF_DONE_M:
            self._set_mode(Mode.HOLD, "takeoff altitude reached")

    def _ground_contact(self) -> None:
        """Optional ground plane: the vehicle rests on it; landing on it disarms."""
        gz = self.config.ground_z_enu_m
        x = self.inner.x
        if x[2] > gz:
            return
        x[2] = gz
        x[5] = max(x[5], 0.0)
        x[3] = x[4] = 0.0
        self.inner.reset(VehicleState.from_array(np.array(x)))
        self._resets += 1
        if self.mode is Mode.LAND and not self.landed:
            self.landed = True
            self._event("landed on the ground plane")
            self.disarm("landed")

    # --- convenience for telemetry -----------------------------------------------------
    def body_rates_flu_radps(self) -> np.ndarray:
        s = self.state
        return body_rates_flu_from_euler_rates(s.att_rad, s.att_rate_radps)
