"""The mission service (bridge/mavlink/mission_service.py) on a stand-in core and links: the
MISSION_CURRENT / MISSION_ITEM_REACHED schedule as PX4 sends them, and the mission commands."""
import math

import pytest
from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink.mission_service import MISSION_CURRENT_PERIOD_S, REACHED_REPEATS, MissionService
from sim.mission import NAV_RETURN_TO_LAUNCH, NAV_WAYPOINT, MissionItem
from bridge.mavlink.telemetry import TelemetryBuilder
from sim.modes import Mode
from sim.scenario import GeodeticOrigin

M = mavlink
ORIGIN = GeodeticOrigin()
HOME_UP_M = -5.0


class Core:
    """The autopilot core's mission API, recorded."""

    def __init__(self):
        self.config = type("Config", (), {"sys_id": 1})()
        self.mission_items, self.mission_current_seq, self.mission_state = [], 0, 1
        self.reached, self.modes, self.repositions = [], [], []
        self.armed = False

    def drain_mission_reached(self):
        out, self.reached = self.reached, []
        return out

    def set_mission(self, items):
        self.mission_items, self.mission_current_seq = list(items), 0

    def set_mission_current(self, seq):
        if not 0 <= seq < len(self.mission_items):
            return f"item {seq} not in the mission"
        self.mission_current_seq = seq
        return None

    def request_mode(self, mode):
        self.modes.append(mode)

    def arm(self):
        self.armed = True

    def request_reposition(self, p_enu_m, ground_speed_mps=-1.0, yaw_rad=math.nan):
        self.repositions.append((p_enu_m, ground_speed_mps, yaw_rad))


class Telemetry:
    """What the service reads of the telemetry, with the real MISSION_* builders."""

    origin, home_up_m, local_origin_enu_m = ORIGIN, HOME_UP_M, (0.0, 0.0, HOME_UP_M)
    mission_current = TelemetryBuilder.mission_current
    mission_item_reached = TelemetryBuilder.mission_item_reached

    def __init__(self, core):
        self.core = core


class Link:
    def __init__(self, remote=("127.0.0.1", 14550)):
        self.remote = remote
        self.mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
        self.sent = []

    def send(self, msg):
        self.sent.append(msg)

    def types(self):
        out = [m.get_type() for m in self.sent]
        self.sent.clear()
        return out


def _from_gcs(msg):
    msg._header.srcSystem, msg._header.srcComponent = 255, 190
    return msg


@pytest.fixture
def service():
    core = Core()
    rejected = []
    svc = MissionService(core, Telemetry(core), lambda reason, detail="", counted=False: rejected.append(reason),
                         lambda text, severity: None, lambda: 0.0)
    return svc, core, rejected


def test_mission_current_on_change_and_at_1_hz_on_links_with_a_peer(service):
    svc, core, _ = service
    gcs, silent = Link(), Link(remote=None)
    svc.send_due(0.0, [gcs, silent])
    assert gcs.types() == ["MISSION_CURRENT"] and silent.sent == []
    svc.send_due(0.5, [gcs])
    assert gcs.types() == []
    core.mission_items, core.mission_current_seq = [object()] * 3, 2
    svc.send_due(0.6, [gcs])
    (cur,) = gcs.sent
    assert (cur.seq, cur.total) == (2, 3)
    gcs.sent.clear()
    svc.send_due(0.9 * MISSION_CURRENT_PERIOD_S, [gcs])
    assert gcs.types() == []
    svc.send_due(MISSION_CURRENT_PERIOD_S + 0.01, [gcs])  # the 1 Hz tick keeps its own pace
    assert gcs.types() == ["MISSION_CURRENT"]


def test_without_a_mission_total_is_uint16_max(service):
    svc, core, _ = service
    gcs = Link()
    svc.send_due(0.0, [gcs])
    assert gcs.sent[0].total == 65535


def test_each_item_reached_at_once_then_the_last_repeated_ten_times(service):
    svc, core, _ = service
    gcs = Link()
    core.mission_items = [object()] * 3
    core.reached = [0, 1]
    svc.send_due(0.0, [gcs])
    assert [m.seq for m in gcs.sent if m.get_type() == "MISSION_ITEM_REACHED"] == [0, 1]
    repeats = 0
    for k in range(1, REACHED_REPEATS + 5):
        gcs.sent.clear()
        svc.send_due(k * (MISSION_CURRENT_PERIOD_S + 0.01), [gcs])
        reached = [m.seq for m in gcs.sent if m.get_type() == "MISSION_ITEM_REACHED"]
        assert reached in ([], [1])
        repeats += len(reached)
    assert repeats == REACHED_REPEATS


def test_mission_start_needs_a_mission_then_selects_mission_and_arms(service):
    svc, core, rejected = service
    nan = math.nan
    assert svc.command(M.MAV_CMD_MISSION_START, [0.0, 0.0] + [nan] * 5, None) == M.MAV_RESULT_DENIED
    assert "mission start refused" in rejected
    core.mission_items = [object()] * 3
    assert svc.command(M.MAV_CMD_MISSION_START, [9.0, 0.0] + [nan] * 5, None) == M.MAV_RESULT_DENIED
    assert svc.command(M.MAV_CMD_MISSION_START, [2.0, 0.0] + [nan] * 5, None) == M.MAV_RESULT_ACCEPTED
    assert core.mission_current_seq == 2 and core.modes == [Mode.MISSION] and core.armed


def test_set_mission_current_and_return_to_launch(service):
    svc, core, _ = service
    core.mission_items = [object()] * 3
    assert svc.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, [1.0] + [0.0] * 6, None) == M.MAV_RESULT_ACCEPTED
    assert core.mission_current_seq == 1
    assert svc.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, [-1.0] + [0.0] * 6, None) == M.MAV_RESULT_ACCEPTED
    assert core.mission_current_seq == 1  # -1: no change
    assert svc.command(M.MAV_CMD_DO_SET_MISSION_CURRENT, [5.0] + [0.0] * 6, None) == M.MAV_RESULT_DENIED
    assert svc.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH, [0.0] * 7, None) == M.MAV_RESULT_ACCEPTED
    assert core.modes == [Mode.RTL]
    assert svc.command(M.MAV_CMD_COMPONENT_ARM_DISARM, [1.0] + [0.0] * 6, None) is None  # not a mission command


def test_reposition_as_command_int_over_home_and_as_command_long_amsl(service):
    svc, core, rejected = service
    lat_e7, lon_e7 = round(ORIGIN.lat_deg * 1e7) + 900, round(ORIGIN.lon_deg * 1e7)
    p = [2.0, 1.0, 0.0, 90.0, lat_e7, lon_e7, 3.0]
    assert svc.command(M.MAV_CMD_DO_REPOSITION, p, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT) == M.MAV_RESULT_ACCEPTED
    (target, speed, yaw), = core.repositions
    assert target == pytest.approx((0.0, 10.02, HOME_UP_M + 3.0), abs=0.02)  # 900e-7 degrees north, 3 m over home
    assert (speed, yaw) == (2.0, pytest.approx(0.0))  # heading 90 deg (east, from north): the paper's psi 0
    p = [-1.0, 1.0, 0.0, math.nan, math.nan, math.nan, ORIGIN.alt_m + 4.0]
    assert svc.command(M.MAV_CMD_DO_REPOSITION, p, None) == M.MAV_RESULT_ACCEPTED
    target, speed, yaw = core.repositions[-1]
    assert math.isnan(target[0]) and math.isnan(target[1]) and target[2] == pytest.approx(4.0)  # keep x, y
    assert speed == -1.0 and math.isnan(yaw)
    int_unset = [0.0, 1.0, 0.0, math.nan, 2**31 - 1, 2**31 - 1, math.nan]
    assert svc.command(M.MAV_CMD_DO_REPOSITION, int_unset, M.MAV_FRAME_GLOBAL_INT) == M.MAV_RESULT_ACCEPTED
    assert all(math.isnan(v) for v in core.repositions[-1][0])
    assert svc.command(M.MAV_CMD_DO_REPOSITION, p, M.MAV_FRAME_LOCAL_NED) == M.MAV_RESULT_DENIED
    assert "reposition refused" in rejected


def test_mission_messages_for_another_vehicle_are_refused(service):
    svc, core, rejected = service
    gcs = Link()
    svc.handlers["MISSION_REQUEST_LIST"](gcs, _from_gcs(gcs.mav.mission_request_list_encode(7, 1, 0)))
    assert rejected == ["wrong target"] and gcs.sent == []
    svc.handlers["MISSION_REQUEST_LIST"](gcs, _from_gcs(gcs.mav.mission_request_list_encode(1, M.MAV_COMP_ID_MISSIONPLANNER, 0)))
    (count,) = gcs.sent
    assert count.get_type() == "MISSION_COUNT" and count.count == 0 and count.target_system == 255


def test_a_mission_the_core_got_elsewhere_downloads_in_global_int(service):
    """A scenario's mission (set on the core, not uploaded): MISSION_COUNT and the items as
    MISSION_ITEM_INT in MAV_FRAME_GLOBAL_INT (AMSL) and MAV_FRAME_MISSION."""
    svc, core, _ = service
    gcs = Link()
    core.mission_items = (MissionItem(NAV_WAYPOINT, (0.0, 10.0, 3.0), param2=0.5), MissionItem(NAV_RETURN_TO_LAUNCH))
    svc.handlers["MISSION_REQUEST_LIST"](gcs, _from_gcs(gcs.mav.mission_request_list_encode(1, 1, 0)))
    assert gcs.sent[-1].count == 2
    svc.handlers["MISSION_REQUEST_INT"](gcs, _from_gcs(gcs.mav.mission_request_int_encode(1, 1, 0, 0)))
    svc.handlers["MISSION_REQUEST_INT"](gcs, _from_gcs(gcs.mav.mission_request_int_encode(1, 1, 1, 0)))
    wp, rtl = gcs.sent[-2:]
    assert (wp.frame, wp.command, wp.param2) == (M.MAV_FRAME_GLOBAL_INT, NAV_WAYPOINT, 0.5)
    assert wp.x - round(ORIGIN.lat_deg * 1e7) == pytest.approx(898, abs=1)  # 10 m north
    assert wp.z == pytest.approx(ORIGIN.alt_m + 3.0)
    assert (rtl.frame, rtl.command) == (M.MAV_FRAME_MISSION, NAV_RETURN_TO_LAUNCH)


def test_a_mission_the_core_holds_from_boot_is_downloaded():
    """A scenario's mission stored in the core before the service exists: the first download
    returns it, not an empty plan."""
    core = Core()
    core.mission_items = (MissionItem(NAV_RETURN_TO_LAUNCH),)
    svc = MissionService(core, Telemetry(core), lambda *a, **k: None, lambda text, severity: None, lambda: 0.0)
    gcs = Link()
    svc.handlers["MISSION_REQUEST_LIST"](gcs, _from_gcs(gcs.mav.mission_request_list_encode(1, 1, 0)))
    assert gcs.sent[-1].count == 1


def test_a_base_mode_without_custom_mode_selects_as_px4_does():
    """PX4's commander, DO_SET_MODE without MAV_MODE_FLAG_CUSTOM_MODE_ENABLED: AUTO is
    AUTO.MISSION, manual input alone MANUAL; POSCTL and STABILIZED are not flown here."""
    from pymavlink.dialects.v20 import common as mavlink

    from bridge.mavlink.services import mode_of_base_mode
    from sim.modes import Mode
    assert mode_of_base_mode(mavlink.MAV_MODE_FLAG_AUTO_ENABLED) is Mode.MISSION
    assert mode_of_base_mode(mavlink.MAV_MODE_FLAG_AUTO_ENABLED | mavlink.MAV_MODE_FLAG_SAFETY_ARMED) is Mode.MISSION
    assert mode_of_base_mode(mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED) is Mode.MANUAL
    assert mode_of_base_mode(mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED | mavlink.MAV_MODE_FLAG_GUIDED_ENABLED) is None
    assert mode_of_base_mode(mavlink.MAV_MODE_FLAG_SAFETY_ARMED) is None
