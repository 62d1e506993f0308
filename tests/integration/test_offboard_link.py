"""The agent's end of the offboard link in lockstep (bridge/mavlink/offboard.py), against a
scripted autopilot on a real UDP socket: the resend is never starved by other telemetry, and a
step's attitude is never paired with another step's position."""
from __future__ import annotations

import socket
import threading
import time

from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink.offboard import OffboardLink


def _udp() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def _free_port() -> int:
    s = _udp()
    port = s.getsockname()[1]
    s.close()
    return port


def _state(enc, t_ms: int, x_m: float) -> tuple[bytes, bytes]:
    pos = bytes(enc.local_position_ned_encode(t_ms, x_m, 0, -5.0, 0, 0, 0).pack(enc))
    att = bytes(enc.attitude_quaternion_encode(t_ms, 1.0, 0, 0, 0, 0, 0, 0).pack(enc))
    return pos, att


def test_a_lost_reply_is_asked_for_again_while_other_telemetry_keeps_arriving():
    """The autopilot streams its state stamped 0 every 5 ms (as its wall-clock-paced telemetry
    does) and answers only the fourth setpoint: the resend's back-off (10, 20, 40 ms) must run
    on its own clock, not restart with every packet that arrives (a run once waited 10 s)."""
    ap = _udp()
    port = _free_port()
    link = OffboardLink(port, 1, autopilot=ap.getsockname(), exact_pairing=True).open()
    enc = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
    stop = threading.Event()
    setpoints = []

    def autopilot() -> None:
        ap.settimeout(0.005)
        while not stop.is_set():
            for data in _state(enc, 0, 1.0):
                ap.sendto(data, ("127.0.0.1", port))
            try:
                data, _ = ap.recvfrom(65535)
            except socket.timeout:
                continue
            setpoints.append(data)
            if len(setpoints) == 4:
                for data in _state(enc, 4, 2.0):
                    ap.sendto(data, ("127.0.0.1", port))

    thread = threading.Thread(target=autopilot, daemon=True)
    thread.start()
    try:
        t0 = time.monotonic()
        tel = link.exchange(lambda: link.send_attitude_target(0, (0.0, 0.0, 0.0), 0.4), 4, 0.01, 3.0)
        took_s = time.monotonic() - t0
    finally:
        stop.set()
        thread.join(1.0)
        link.close()
        ap.close()
    assert tel.time_boot_ms == 4 and tel.p_enu_m[1] == 2.0  # NED x is ENU y
    assert link.resent == 3 and len(setpoints) == 4
    assert took_s < 1.0, took_s  # 10 + 20 + 40 ms of back-off, not the 3 s watchdog


def test_lockstep_telemetry_pairs_only_a_position_and_an_attitude_of_the_same_stamp():
    ap = _udp()
    port = _free_port()
    link = OffboardLink(port, 1, autopilot=ap.getsockname(), exact_pairing=True).open()
    enc = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)
    try:
        pos0, att0 = _state(enc, 0, 1.0)
        _, att4 = _state(enc, 4, 2.0)  # step 4's position was lost
        for data in (pos0, att0, att4):
            ap.sendto(data, ("127.0.0.1", port))
        while link.poll(0.2) is not None:
            pass
        assert link.telemetry.time_boot_ms == 0  # not step 4's attitude with step 0's position
        pos4, att4 = _state(enc, 4, 2.0)
        for data in (pos4, att4):
            ap.sendto(data, ("127.0.0.1", port))
        while link.poll(0.2) is not None:
            pass
        assert link.telemetry.time_boot_ms == 4 and link.telemetry.p_enu_m[1] == 2.0
    finally:
        link.close()
        ap.close()
