"""The autopilot core's auto navigation: AUTO.MISSION (sim/mission_flight.py), AUTO.RTL
(sim/rtl.py), the reposition (MAV_CMD_DO_REPOSITION, "go to": PX4 flies to the point in
AUTO.LOITER and holds there) and home, and the commands the link calls for them.

Pure. ``AutopilotNavigation`` is a part of sim/autopilot.py's ``Autopilot`` (a mixin: it uses
the core's modes, parameters, reported state, ground and ``_fly_position``), kept in its own
module so that the core stays one module of one job. Each auto mode's setpoint is flown by the
position controller (sim/position_control.py) as an offboard position setpoint is; while a
mission or a return lands, the ground and the land detector see AUTO.LAND (sim/ground.py: the
landing's ground level, the spool-down to MPC_THR_MIN on contact, the land detector's descent),
and the commander's COM_DISARM_LAND disarms it once landed (sim/modes.py).

Home (``home_enu_m``): where the vehicle armed, as PX4's commander sets home on arming; before
the first arming, where it booted.
"""
from __future__ import annotations

import math
from typing import Sequence

from sim.goto import DEFAULT_SPEED, NAN, Approach, cruise_speed_mps
from sim.land_detector import CLOSE_TO_GROUND_M
from sim.mission import MissionItem
from sim.mission_flight import MissionFlight, NavStep
from sim.modes import Mode
from sim.rtl import ReturnToLaunch

NAV_MODES = (Mode.MISSION, Mode.RTL)


class AutopilotNavigation:
    """The mission, the return, the reposition target and home of one vehicle's core."""

    def _init_navigation(self, boot_enu_m) -> None:
        self.mission = MissionFlight()
        self.rtl = ReturnToLaunch()
        self.approach = Approach()  # sim/goto.py: the reference the auto modes fly
        self._home_enu_m = tuple(float(c) for c in boot_enu_m)
        self._reposition: tuple[tuple[float, float, float], float, float] | None = None  # (target, speed, yaw)
        self._nav_landing = False  # the auto mode flown is landing
        self._nav_taking_off = False

    # --- the link's commands -----------------------------------------------------------------
    def set_mission(self, items: Sequence[MissionItem]) -> str | None:
        """Replace the mission (None: stored, current item 0; else why refused: the first item
        ``MissionItem.refusal`` refuses, the stored mission kept). In AUTO.MISSION the new
        mission is flown from its item 0 at once."""
        why = self.mission.set_items(items)
        if why is not None:
            self.reject(why)
            return why
        if self.mode is Mode.MISSION:
            self.mission.enter(self.measured_state.p_enu_m, self.landed)
        return None

    @property
    def mission_items(self) -> tuple[MissionItem, ...]:
        return self.mission.items

    def set_mission_current(self, seq: int) -> str | None:
        """Make item ``seq`` current (MISSION_SET_CURRENT, DO_SET_MISSION_CURRENT, MISSION_START's
        first item); in AUTO.MISSION it is flown at once. None: done; else why refused."""
        return self.mission.set_current(seq)

    @property
    def mission_current_seq(self) -> int:
        """MISSION_CURRENT.seq: the item being flown (or to be flown on entering AUTO.MISSION)."""
        return self.mission.current_seq

    @property
    def mission_state(self) -> int:
        """MAVLink's MISSION_STATE: no mission 1, not started 2, active 3, paused 4, complete 5."""
        return self.mission.state(self.mode is Mode.MISSION)

    def drain_mission_reached(self) -> list[int]:
        """The seqs reached since the last drain, in order (MISSION_ITEM_REACHED)."""
        return self.mission.drain_reached()

    def request_reposition(self, p_enu_m: tuple[float, float, float], ground_speed_mps: float = DEFAULT_SPEED,
                           yaw_rad: float = NAN) -> str | None:
        """MAV_CMD_DO_REPOSITION: fly to ``p_enu_m`` (m, ENU; a NaN x and y, or z: keep the
        current ones) in AUTO.LOITER and hold there, at ``ground_speed_mps`` (<= 0 or NaN:
        MPC_XY_CRUISE), turning to ``yaw_rad`` (the paper's psi, ENU yaw from east; NaN: keep).
        None: done; else why refused (bad input counted in ``rejected``; disarmed: PX4 ignores
        a reposition until armed)."""
        x, y, z = (float(c) for c in p_enu_m)
        why = None
        if math.isnan(x) != math.isnan(y):
            why = "reposition refused: x and y must both be given or both be NaN"
        elif any(math.isinf(c) for c in (x, y, z, ground_speed_mps, yaw_rad)):
            why = "reposition refused: a position, speed or yaw is not finite"
        if why is not None:
            self.reject(why)
            return why
        if not self.armed:
            return "reposition refused: disarmed"
        why = self.request_mode(Mode.HOLD)
        if why is not None:
            return why
        px, py, pz = self.measured_state.p_enu_m.tolist()
        target = (px if math.isnan(x) else x, py if math.isnan(y) else y, pz if math.isnan(z) else z)
        speed = DEFAULT_SPEED if math.isnan(ground_speed_mps) else float(ground_speed_mps)
        self._reposition = (target, speed, float(yaw_rad))
        return None

    @property
    def home_enu_m(self) -> tuple[float, float, float]:
        return self._home_enu_m

    # --- the core's hooks ------------------------------------------------------------------
    def _navigation_refusal(self, mode: Mode) -> str | None:
        """Why an auto mode cannot be flown now (PX4's commander refuses AUTO.MISSION without one)."""
        if mode is Mode.MISSION and not self.mission.items:
            return "AUTO.MISSION refused: no mission"
        return None

    def _set_home(self) -> None:
        self._home_enu_m = tuple(float(c) for c in self.measured_state.p_enu_m)

    def _enter_navigation(self, mode: Mode, p_enu_m) -> None:
        """A mode is entered at the reported position: a reposition ends, an auto mode starts."""
        self._reposition = None
        self._nav_landing = self._nav_taking_off = False
        self.approach.reset(p_enu_m, self.measured_state.v_enu_mps.tolist())
        if mode is Mode.MISSION:
            self.mission.enter(p_enu_m, self.landed)
        elif mode is Mode.RTL:
            self.rtl.enter(p_enu_m, self._home_enu_m, self.landed, self.params)
            self.modes.note(f"AUTO.RTL: {self.rtl.phase.value} (return altitude z {self.rtl.return_z_enu_m:.2f} m, "
                            f"home {tuple(round(c, 2) for c in self._home_enu_m)})")

    def _navigation_flies(self, mode: Mode) -> bool:
        return mode in NAV_MODES or (mode is Mode.HOLD and self._reposition is not None)

    @property
    def _ground_mode(self) -> Mode:
        """The mode the ground and the land detector see: AUTO.LAND while an auto mode lands,
        AUTO.TAKEOFF while a mission takes off, else the mode."""
        if self._navigation_flies(self.mode):
            if self._nav_landing:
                return Mode.LAND
            if self._nav_taking_off:
                return Mode.TAKEOFF
        return self.mode

    def _fly_navigation(self) -> None:
        """One outer tick of AUTO.MISSION, AUTO.RTL or a reposition, on the position controller."""
        p = self.params
        pos = self.measured_state.p_enu_m.tolist()
        if self.mode is Mode.MISSION:
            plane = self.ground.plane_z_enu_m  # without one, no ground outside a landing (sim/ground.py)
            on_ground = plane is not None and pos[2] - plane < CLOSE_TO_GROUND_M
            finished = self.mission.finished
            step = self.mission.step(self.t_s, pos, self.landed, p, on_ground)
            if self.mission.finished and not finished:
                self.modes.note("mission finished, " + ("landed" if step.landing else
                                                        "returning" if step.enter_rtl else "loitering"))
        elif self.mode is Mode.RTL:
            phase = self.rtl.phase
            step = self.rtl.step(self.t_s, pos, self.landed, p)
            if self.rtl.phase is not phase:
                self.modes.note(f"AUTO.RTL: {self.rtl.phase.value}")
        else:
            target, speed, yaw = self._reposition
            step = NavStep(target, cruise_speed_mps(p, speed), yaw)
        if step.landing and not self._nav_landing:
            self.ground.enter(Mode.LAND, float(self.inner.x[2]))  # the landing's ground level
        self._nav_landing, self._nav_taking_off = step.landing, step.taking_off
        sp = self.approach.setpoint(step.target_enu_m, step.speed_mps, p["MPC_ACC_HOR"], 1.0 / self.config.outer_rate_hz,
                                    step.yaw_rad, p["MPC_LAND_SPEED"] if step.landing else None)
        touching = self.ground.touching(self._ground_mode)
        self._fly_position(sp, p["MPC_THR_MIN"] * self.config.thrust_full_scale_n if touching else math.inf)
        if step.enter_rtl:
            self.modes.set_mode(Mode.RTL, "mission item NAV_RETURN_TO_LAUNCH")
