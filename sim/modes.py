"""PX4's navigation modes and the rules that move a vehicle between them: arming, OFFBOARD
engagement and the offboard-loss failsafe (docs/design/processes.md, the vehicle life cycle).

Pure: no sockets, no clocks of its own. ``FlightModes`` holds the mode, the armed flag and the
failsafe of one vehicle; what each mode flies (the offboard setpoint, the hold and landing law
of sim/hold_land.py) is the autopilot core's (sim/autopilot.py), which it tells of every
change of mode or arming (``on_enter``) so that the mode's controller takes its references.

The rules:
- OFFBOARD may be selected, and the vehicle armed in it, while the last offboard setpoint (any
  supported kind: SET_ATTITUDE_TARGET, SET_POSITION_TARGET_LOCAL_NED / _GLOBAL_INT) is no older
  than COM_OF_LOSS_T: one fresh setpoint is enough, as in PX4's code (v1.14+:
  HealthAndArmingChecks/checks/offboardCheck.cpp, offboard_control_mode younger than
  COM_OF_LOSS_T; before: the commander's ``_offboard_available``). As PX4 does, OFFBOARD may be
  selected while disarmed; arming then engages offboard at once. The sim time of every
  engagement is recorded.
- Offboard loss (no setpoint for COM_OF_LOSS_T of sim time): disarmed, back to HOLD; armed,
  failsafe: hold at once, then after COM_FAIL_ACT_T the COM_OBL_RC_ACT action (default land).
  Selecting a mode during the delay cancels the pending action, as PX4 lets a pilot do. The
  action RETURN enters AUTO.RTL (sim/rtl.py).
- A mode the core cannot fly now is refused with its reason (``mode_refusal``: AUTO.MISSION
  without a mission, as PX4's commander refuses it).

PX4's custom_mode: main mode << 16 | sub mode << 24 (px4_custom_mode.h).
"""
from __future__ import annotations

import enum
from collections import deque
from typing import Callable

from sim.params import OBL_ACT_DISARM, OBL_ACT_LAND, OBL_ACT_RETURN, OBL_ACT_TERMINATE, ParamTable
from sim.setpoints import SetpointStream

# px4_custom_mode.h
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO = 1, 2, 3, 4
PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD, PX4_MAIN_STABILIZED = 5, 6, 7
PX4_SUB_AUTO_READY, PX4_SUB_AUTO_TAKEOFF, PX4_SUB_AUTO_LOITER = 1, 2, 3
PX4_SUB_AUTO_MISSION, PX4_SUB_AUTO_RTL, PX4_SUB_AUTO_LAND = 4, 5, 6
MAIN_MODE_SHIFT, SUB_MODE_SHIFT, MODE_FIELD_MASK = 16, 24, 0xFF  # custom_mode's two bytes

EVENTS_KEPT = 1000  # undrained events beyond these are dropped, oldest first
TIME_TOLERANCE_S = 1e-9  # sim times this close are equal (a time is a sum of outer steps)


def px4_mode_fields(custom_mode: int) -> tuple[int, int]:
    """(main mode, sub mode) of a PX4 custom_mode."""
    return (custom_mode >> MAIN_MODE_SHIFT) & MODE_FIELD_MASK, (custom_mode >> SUB_MODE_SHIFT) & MODE_FIELD_MASK


class Mode(enum.Enum):
    """Supported PX4 navigation modes, valued (main mode, sub mode)."""

    MANUAL = (PX4_MAIN_MANUAL, 0)
    TAKEOFF = (PX4_MAIN_AUTO, PX4_SUB_AUTO_TAKEOFF)
    HOLD = (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER)
    LAND = (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND)
    MISSION = (PX4_MAIN_AUTO, PX4_SUB_AUTO_MISSION)
    RTL = (PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL)
    OFFBOARD = (PX4_MAIN_OFFBOARD, 0)

    @property
    def main_mode(self) -> int:
        return self.value[0]

    @property
    def sub_mode(self) -> int:
        return self.value[1]

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << MAIN_MODE_SHIFT) | (sub << SUB_MODE_SHIFT)

    @property
    def px4_name(self) -> str:
        return {"HOLD": "AUTO.LOITER", "LAND": "AUTO.LAND", "TAKEOFF": "AUTO.TAKEOFF",
                "MISSION": "AUTO.MISSION", "RTL": "AUTO.RTL"}.get(self.name, self.name)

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
        return cls.from_px4(*px4_mode_fields(custom_mode))


class FlightModes:
    """The mode, armed flag and offboard-loss failsafe of one vehicle, and their transitions.

    stream: the offboard setpoints (sim/setpoints.py) the engagement rule looks at; params: the
    vehicle's table (COM_OF_LOSS_T, COM_FAIL_ACT_T, COM_OBL_RC_ACT are read when used, so a
    PARAM_SET acts at once); clock: sim time now (s); on_enter(mode): called on arming and on
    every change of mode, before OFFBOARD engages; on_disarm(): called on disarming;
    mode_refusal(mode): why the core cannot fly ``mode`` now (None: it can).
    ``events``: (sim time s, text) of every transition and refusal, for the shell to announce.
    """

    def __init__(self, initial_mode: Mode, stream: SetpointStream, params: ParamTable, *,
                 clock: Callable[[], float],
                 on_enter: Callable[[Mode], None], on_disarm: Callable[[], None],
                 mode_refusal: Callable[[Mode], str | None] = lambda mode: None) -> None:
        self.mode = initial_mode
        self.armed = False
        self.landed = True  # the land detector's verdict (land_detected); disarmed: on the ground
        self._in_air_since_arming = False
        self.engaged_at_s: float | None = None
        self.engagements: list[float] = []
        self.failsafe = False
        self.failsafe_since_s: float | None = None
        self._failsafe_action: int | None = None
        self.events: deque[tuple[float, str]] = deque(maxlen=EVENTS_KEPT)
        self._stream = stream
        self._params = params
        self._clock = clock
        self._on_enter = on_enter
        self._on_disarm = on_disarm
        self._mode_refusal = mode_refusal

    def _event(self, text: str) -> None:
        self.events.append((self._clock(), text))

    def note(self, text: str) -> None:
        """Record an event of the core's own (a mission finished, a return's phase)."""
        self._event(text)

    # --- the engagement rule ---------------------------------------------------------------
    def stream_ok(self) -> bool:
        """The last offboard setpoint is no older than COM_OF_LOSS_T (PX4's offboard signal)."""
        st = self._stream
        return st.count >= 1 and not st.lost(self._clock(), self._params["COM_OF_LOSS_T"])

    def _offboard_refusal(self) -> str:
        st = self._stream
        if st.count == 0:
            return "offboard refused: no setpoint stream"
        return (f"offboard refused: last setpoint {self._clock() - st.last_s:.2f} s old, "
                f"over COM_OF_LOSS_T {self._params['COM_OF_LOSS_T']:g} s")

    # --- commands --------------------------------------------------------------------------
    def request_mode(self, mode: Mode) -> str | None:
        """Select a mode; None if done, else why refused (state unchanged)."""
        if mode is Mode.OFFBOARD and not self.stream_ok():
            why = self._offboard_refusal()
            self._event(why)
            return why
        why = self._mode_refusal(mode)
        if why is not None:
            self._event(why)
            return why
        self.cancel_failsafe()
        self.set_mode(mode, "commanded")
        return None

    def arm(self) -> str | None:
        if self.armed:
            return None
        if self.mode is Mode.OFFBOARD and not self.stream_ok():
            why = "arming refused: OFFBOARD selected but no fresh setpoint stream"
            self._event(why)
            return why
        self.armed = True
        self._in_air_since_arming = False  # the land detector's hook sets it (land_detected)
        self._on_enter(self.mode)
        self._event(f"armed in {self.mode.px4_name}")
        if self.mode is Mode.OFFBOARD:
            self._engage()
        return None

    def disarm(self, reason: str = "commanded") -> None:
        if not self.armed:
            return
        self.armed = False
        self.landed = True  # PX4: a disarmed multicopter is landed
        self._on_disarm()
        self.cancel_failsafe()
        self._event(f"disarmed ({reason}), vehicle frozen")

    def set_mode(self, mode: Mode, why: str) -> None:
        """Change mode (no check: the caller's rule allowed it); nothing if already in it."""
        if mode is self.mode:
            return
        old = self.mode
        self.mode = mode
        self._event(f"mode {old.px4_name} -> {mode.px4_name} ({why})")
        self._on_enter(mode)
        if mode is Mode.OFFBOARD and self.armed:
            self._engage()

    def _engage(self) -> None:
        t = self._clock()
        if self.engaged_at_s is None:
            self.engaged_at_s = t
        self.engagements.append(t)
        self._event(f"offboard engaged at sim time {t:.3f} s")

    def cancel_failsafe(self) -> None:
        if self.failsafe:
            self._event("failsafe cleared")
        self.failsafe = False
        self.failsafe_since_s = None
        self._failsafe_action = None

    # --- the land detector's hooks (sim/land_detector.py) ------------------------------------
    def land_detected(self, landed: bool, landed_since_s: float | None, t_s: float) -> None:
        """The land detector's verdict at an outer tick. As PX4's commander: once the vehicle has
        been in the air since arming, landed for COM_DISARM_LAND seconds disarms it (a negative
        COM_DISARM_LAND: never); landing in AUTO.LAND is announced."""
        if not self.armed:
            return
        if not landed:
            self._in_air_since_arming = True
            self.landed = False
            return
        if not self.landed and self._in_air_since_arming:
            self._event("landed (land detector)")
        self.landed = True
        delay_s = self._params["COM_DISARM_LAND"]
        if (self._in_air_since_arming and delay_s >= 0.0 and landed_since_s is not None
                and t_s - landed_since_s >= delay_s - TIME_TOLERANCE_S):
            self.disarm(f"landed {delay_s:g} s (COM_DISARM_LAND)")

    # --- the outer tick ----------------------------------------------------------------------
    def outer_tick(self, t_s: float) -> None:
        """The transitions due at an outer boundary: offboard loss, then the failsafe action.
        Afterwards the core flies the mode it leaves (nothing if disarmed)."""
        loss_t = self._params["COM_OF_LOSS_T"]
        lost = self._stream.lost(t_s, loss_t)
        if not self.armed:
            if self.mode is Mode.OFFBOARD and lost:
                self.set_mode(Mode.HOLD, "offboard setpoints lost while disarmed")
            return
        if self.mode is Mode.OFFBOARD:
            if not lost:
                return
            self.failsafe = True
            self.failsafe_since_s = t_s
            self._failsafe_action = int(self._params["COM_OBL_RC_ACT"])
            self.set_mode(Mode.HOLD, f"failsafe: no offboard setpoint for {loss_t:g} s")
        if self.failsafe and self._failsafe_action is not None:
            if t_s - self.failsafe_since_s >= self._params["COM_FAIL_ACT_T"]:
                self._apply_failsafe_action(self._failsafe_action)

    def _apply_failsafe_action(self, action: int) -> None:
        self._failsafe_action = None
        if action == OBL_ACT_LAND:
            self.set_mode(Mode.LAND, "failsafe action")
        elif action == OBL_ACT_RETURN:
            self.set_mode(Mode.RTL, "failsafe action")
        elif action in (OBL_ACT_TERMINATE, OBL_ACT_DISARM):
            self.disarm("failsafe action")
        else:
            self._event("failsafe action: hold")


class FlightModeView:
    """What the modes say, as attributes of the autopilot core (sim/autopilot.py), which holds
    its ``FlightModes`` as ``modes``; and the mode and arming commands it passes on."""

    modes: FlightModes

    @property
    def mode(self) -> Mode:
        return self.modes.mode

    @property
    def custom_mode(self) -> int:
        return self.modes.mode.custom_mode

    @property
    def armed(self) -> bool:
        return self.modes.armed

    @property
    def failsafe(self) -> bool:
        return self.modes.failsafe

    @property
    def failsafe_since_s(self) -> float | None:
        return self.modes.failsafe_since_s

    @property
    def engaged_at_s(self) -> float | None:
        """Sim time of the first OFFBOARD engagement (None before it)."""
        return self.modes.engaged_at_s

    @property
    def engagements(self) -> list[float]:
        return self.modes.engagements

    @property
    def events(self) -> deque[tuple[float, str]]:
        return self.modes.events

    def drain_events(self) -> list[tuple[float, str]]:
        out = list(self.modes.events)
        self.modes.events.clear()
        return out

    def stream_ok(self) -> bool:
        return self.modes.stream_ok()

    def request_mode(self, mode: Mode) -> str | None:
        """Select a mode; None if done, else why refused (state unchanged)."""
        return self.modes.request_mode(mode)

    def disarm(self, reason: str = "commanded") -> None:
        self.modes.disarm(reason)
