"""MAVLink 2 signing and peer pinning (docs/design/security.md), against real autopilot processes
over UDP on 127.0.0.1: each attack as a test with 0 accepted (the signature check alone is
tests/unit/test_mavlink_signing.py). Each attack test prints one row (``ATTACK <name> | attempts | accepted |
what the victim logged``; run with ``-s`` to see them): the attack table of docs/results/security-and-faults.md."""
from __future__ import annotations

import ast
import os
import re
import socket
import subprocess
import sys
import time

import pytest
from pymavlink.dialects.v20 import common as mavlink

from bridge.lab.autopilot_process import connect, start_autopilot, wait_msg
from bridge.mavlink.offboard import OffboardLink
from bridge.mavlink.signing import NEW_STREAM_WINDOW, REPLAYED, signing_timestamp_now
from mavlink_samples import HOVER, KEY, arm_bytes, setpoint_bytes, signed_encoder

M = mavlink
ATTEMPTS = 50
# ------------------------------------------------------------------------------ attacks

def _key_file(tmp_path) -> str:
    path = tmp_path / "vehicle1.key"
    path.write_bytes(KEY)
    path.chmod(0o600)
    return str(path)


def _stop_and_read_log(ap) -> tuple[dict, dict, str]:
    """Stop the autopilot; (rejections by reason, accepted setpoints and arming, the log text)."""
    ap.stop()
    text = open(os.path.join(ap.log_dir, "vehicle1.log")).read()
    stop = re.search(r"stop: .*accepted setpoints (\d+), rejected (\{.*?\}), late", text)
    assert stop, text[-2000:]
    return ast.literal_eval(stop.group(2)), {"setpoints": int(stop.group(1)), "armed": text.count("armed in")}, text


def _logged(rejected: dict, text: str) -> str:
    """What the victim's state log says: the rejections by reason (its stop line) and the kinds
    of message it announced rejecting."""
    kinds = sorted(set(re.findall(r"rejected: [a-z ]+? ([A-Z_]{4,})", text)))
    return f"vehicle1.log: rejected {rejected}" + (f" ({', '.join(kinds)})" if kinds else "")


def _row(name: str, attempts: int, accepted: int, logged: str) -> None:
    print(f"\nATTACK {name} | {attempts} | {accepted} | {logged}")


@pytest.fixture
def signed_lockstep(tmp_path):
    """A signed lockstep autopilot (vehicle 1) and its genuine agent's link, signed, not engaged."""
    ap = start_autopilot(str(tmp_path), "--lockstep", "--signing-key", _key_file(tmp_path))
    link = OffboardLink(int(ap.ports["offboard_port"]), 1, autopilot=("127.0.0.1", int(ap.ports["offboard_local_port"])),
                        signing_key=KEY).open()
    link.wait_heartbeat(10)
    yield ap, link
    link.close()
    ap.stop()


def _attacker() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(0.05)
    return s


def test_attack_unsigned_setpoints_to_a_signed_autopilot_are_refused(signed_lockstep):
    ap, link = signed_lockstep
    dest = ("127.0.0.1", int(ap.ports["offboard_local_port"]))
    gcs_dest = ("127.0.0.1", int(ap.ports["gcs_local_port"]))
    unsigned = mavlink.MAVLink(None, srcSystem=2, srcComponent=191)  # the agent's ids, no key
    rogue = _attacker()
    for i in range(ATTEMPTS // 2):
        rogue.sendto(setpoint_bytes(unsigned), dest)  # from its own port
        link.sock.sendto(setpoint_bytes(unsigned), dest)  # from the agent's own address (a spoofed source)
    gcs = connect(int(ap.ports["gcs_port"]))  # the ground station's configured address
    assert wait_msg(gcs, "HEARTBEAT", timeout=5) is not None
    for _ in range(10):
        gcs.port.sendto(setpoint_bytes(unsigned), gcs_dest)
    # the genuine agent, signed, is still answered: one setpoint, one lockstep reply stamped 0
    link.send_attitude_target(0, (0.0, 0.0, 0.0), HOVER)
    assert link.wait_telemetry(0, 5.0).time_boot_ms == 0
    time.sleep(0.3)
    gcs.close()
    rejected, accepted, text = _stop_and_read_log(ap)
    attempts = ATTEMPTS + 10
    assert accepted["setpoints"] == 1  # the genuine one only
    assert rejected.get("unsigned", 0) == ATTEMPTS // 2 + 10
    assert rejected.get("foreign address", 0) == ATTEMPTS // 2
    _row("unsigned SET_ATTITUDE_TARGET to a signed autopilot", attempts, accepted["setpoints"] - 1, _logged(rejected, text))


def test_attack_an_unsigned_arm_command_to_a_signed_autopilot_is_refused(signed_lockstep):
    ap, link = signed_lockstep
    dest = ("127.0.0.1", int(ap.ports["offboard_local_port"]))
    unsigned = mavlink.MAVLink(None, srcSystem=255, srcComponent=190)
    wrong_key = signed_encoder(bytes(32 * [7]), sys_id=255, comp=190)
    rogue = _attacker()
    acks = 0
    for i in range(ATTEMPTS // 2):
        rogue.sendto(arm_bytes(unsigned), dest)
        link.sock.sendto(arm_bytes(unsigned if i % 2 else wrong_key), dest)
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:  # the rogue never hears an answer either
        try:
            rogue.recvfrom(65535)
            acks += 1
        except socket.timeout:
            pass
    while link.poll(0.0) is not None:
        pass
    assert not link.heartbeat.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    rejected, accepted, text = _stop_and_read_log(ap)
    assert accepted["armed"] == 0 and acks == 0
    assert rejected.get("unsigned", 0) + rejected.get("bad signature", 0) + rejected.get("foreign address", 0) == ATTEMPTS
    assert rejected.get("bad signature", 0) == len(range(0, ATTEMPTS // 2, 2))
    _row("unsigned (or wrongly signed) arm command to a signed autopilot", ATTEMPTS, accepted["armed"], _logged(rejected, text))


def test_attack_a_replayed_signed_setpoint_is_refused(signed_lockstep):
    """Disarmed at t = 0 a lockstep autopilot answers every valid setpoint stamped 0 (the
    pre-engagement stream): there the sim-time stamp protects nothing, and only the signing
    timestamp stops a replay of a captured genuine packet."""
    ap, link = signed_lockstep
    dest = ("127.0.0.1", int(ap.ports["offboard_local_port"]))
    captured = setpoint_bytes(link.mav, 0, thrust=0.9)  # signed by the genuine agent's encoder
    link.sock.sendto(captured, dest)  # delivered once: accepted
    assert link.wait_telemetry(0, 5.0) is not None
    time.sleep(0.2)
    rogue = _attacker()
    for i in range(ATTEMPTS):
        (link.sock if i % 2 else rogue).sendto(captured, dest)  # replayed, from the agent's address or another
    old = signed_encoder(KEY, link_id=3, timestamp=signing_timestamp_now() - 2 * NEW_STREAM_WINDOW)
    for _ in range(10):  # captured two minutes ago on a stream it has not seen
        link.sock.sendto(setpoint_bytes(old, 0, thrust=0.9), dest)
    time.sleep(0.3)
    rejected, accepted, text = _stop_and_read_log(ap)
    assert accepted["setpoints"] == 1
    assert rejected.get(REPLAYED, 0) == ATTEMPTS // 2 + 10
    assert rejected.get("foreign address", 0) == ATTEMPTS // 2
    _row("replayed signed setpoint (old timestamp)", ATTEMPTS + 10, accepted["setpoints"] - 1, _logged(rejected, text))


def _received_by(sock: socket.socket, duration_s: float) -> int:
    n, deadline = 0, time.monotonic() + duration_s
    while time.monotonic() < deadline:
        try:
            sock.recvfrom(65535)
            n += 1
        except socket.timeout:
            pass
    return n


@pytest.mark.parametrize("signed", [True, False], ids=["signed", "unsigned"])
def test_attack_a_forged_heartbeat_does_not_retarget_the_autopilots_replies(tmp_path, signed):
    extra = ("--signing-key", _key_file(tmp_path)) if signed else ()
    ap = start_autopilot(str(tmp_path), "--lockstep", *extra)
    link = OffboardLink(int(ap.ports["offboard_port"]), 1, autopilot=("127.0.0.1", int(ap.ports["offboard_local_port"])),
                        signing_key=KEY if signed else None).open()
    try:
        link.wait_heartbeat(10)
        rogue = _attacker()
        enc = mavlink.MAVLink(None, srcSystem=2, srcComponent=191)
        hb = bytes(enc.heartbeat_encode(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(enc))
        forged = signed_encoder(bytes(32 * [5]))
        hb_bad = bytes(forged.heartbeat_encode(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                       .pack(forged))
        ports = [int(ap.ports["offboard_local_port"])] + ([int(ap.ports["gcs_local_port"])] if signed else [])
        for i in range(ATTEMPTS):
            for port in ports:
                rogue.sendto(hb if i % 2 else hb_bad, ("127.0.0.1", port))
        stolen = _received_by(rogue, 1.5)  # telemetry streams at 50 Hz: re-targeted, it would flood in
        link.send_attitude_target(0, (0.0, 0.0, 0.0), HOVER)  # and the agent still gets its replies
        assert link.wait_telemetry(0, 5.0) is not None
    finally:
        link.close()
    rejected, _, text = _stop_and_read_log(ap)
    assert stolen == 0
    assert rejected.get("foreign address", 0) == ATTEMPTS * len(ports)
    _row(f"forged heartbeat to re-target replies ({'signed' if signed else 'unsigned'} autopilot)",
         ATTEMPTS * len(ports), 0 if stolen == 0 else stolen, _logged(rejected, text))


IMPOSTOR = r"""
import socket, sys, time
from pymavlink.dialects.v20 import common as m
port, n = int(sys.argv[1]), int(sys.argv[2])
enc = m.MAVLink(None, srcSystem=2, srcComponent=191)  # the agent's own ids
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
s.settimeout(0.02)
got = 0
for t_ms in range(n):  # every stamp the lockstep clock could be at, full thrust
    s.sendto(enc.set_attitude_target_encode(t_ms * 4, 2, 1, 7, [1, 0, 0, 0], 0, 0, 0, 1.0).pack(enc), ("127.0.0.1", port))
    try:
        s.recvfrom(65535); got += 1
    except socket.timeout:
        pass
print("REPLIES", got)
"""


def test_attack_setpoints_from_a_second_local_process_pretending_to_be_the_agent(tmp_path):
    """Without signing: the autopilot answers only the agent it was configured for; an
    impostor process with the agent's ids, on another port, moves nothing."""
    ap = start_autopilot(str(tmp_path), "--lockstep")
    link = OffboardLink(int(ap.ports["offboard_port"]), 1,
                        autopilot=("127.0.0.1", int(ap.ports["offboard_local_port"]))).open()
    try:
        link.wait_heartbeat(10)
        for _ in range(12):  # the genuine agent engages: stream, OFFBOARD, arm, one step
            link.send_attitude_target(0, (0.0, 0.0, 0.0), HOVER)
            link.wait_telemetry(0, 5.0)
        link.set_offboard()
        link.arm()
        link.send_attitude_target(0, (0.0, 0.0, 0.0), HOVER)
        assert link.wait_telemetry(4, 5.0).time_boot_ms == 4
        out = subprocess.run([sys.executable, "-c", IMPOSTOR, ap.ports["offboard_local_port"], str(ATTEMPTS)],
                             capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, out.stderr
        # the clock did not move: the genuine setpoint for t = 4 ms is still the one it waits for
        link.send_attitude_target(4, (0.0, 0.0, 0.0), HOVER)
        assert link.wait_telemetry(8, 5.0).time_boot_ms == 8
    finally:
        link.close()
    rejected, accepted, text = _stop_and_read_log(ap)
    assert out.stdout.split() == ["REPLIES", "0"]
    assert accepted["setpoints"] == 12 + 2
    assert rejected.get("foreign address", 0) == ATTEMPTS
    _row("setpoints from a second local process pretending to be the agent (unsigned swarm)", ATTEMPTS, 0, _logged(rejected, text))


# ------------------------------------------------------------------------------ the agent's side

def test_the_agents_link_accepts_only_its_autopilot_and_counts_the_rest(tmp_path):
    """Issue 9: foreign addresses, foreign ids, unsigned and replayed packets are dropped and
    counted by reason, never raised; the agent's own autopilot still gets through."""
    ap_sock, rogue = _attacker(), _attacker()
    link_port = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    link_port.bind(("127.0.0.1", 0))
    port = link_port.getsockname()[1]
    link_port.close()
    link = OffboardLink(port, 1, autopilot=ap_sock.getsockname(), signing_key=KEY).open()
    try:
        autopilot = signed_encoder(KEY, sys_id=2, comp=1)
        hb = bytes(autopilot.heartbeat_encode(M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4, 0, 0, 0).pack(autopilot))
        impostor = signed_encoder(KEY, sys_id=3, comp=1)
        unsigned = mavlink.MAVLink(None, srcSystem=2, srcComponent=1)

        def pos(enc):
            return bytes(enc.local_position_ned_encode(0, 99.0, 0, 0, 0, 0, 0).pack(enc))

        rogue.sendto(pos(autopilot), ("127.0.0.1", port))  # right key and ids, wrong address
        ap_sock.sendto(pos(impostor), ("127.0.0.1", port))  # right address, another vehicle's ids
        ap_sock.sendto(pos(unsigned), ("127.0.0.1", port))
        ap_sock.sendto(b"\xfd\x09garbage", ("127.0.0.1", port))
        ap_sock.sendto(hb, ("127.0.0.1", port))
        ap_sock.sendto(hb, ("127.0.0.1", port))  # replayed
        link.wait_heartbeat(2.0)
        while link.poll(0.1) is not None:
            pass
        assert link.positions.latest is None  # no position from anyone but its autopilot
        assert dict(link.rejected) == {"foreign address": 1, "foreign ids": 1, "unsigned": 1, "garbage": 1, REPLAYED: 1}
        link.send_attitude_target(0, (0.0, 0.0, 0.0), HOVER)  # it sends only to its autopilot
        data, _ = ap_sock.recvfrom(65535)
        assert mavlink.MAVLink(None).parse_buffer(data)[0].get_type() == "SET_ATTITUDE_TARGET"
        assert _received_by(rogue, 0.2) == 0
    finally:
        link.close()
