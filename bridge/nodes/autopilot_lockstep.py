"""The autopilot node's side of the lockstep handshake, the one the agent's offboard link
(bridge/mavlink/offboard.py) implements the other side of (docs/design/time.md):

1. The autopilot starts at sim time t = 0 and does not move on its own.
2. The agent sends SET_ATTITUDE_TARGET, or SET_POSITION_TARGET_LOCAL_NED for a controller's
   Velocity or Position (its time_boot_ms field is the same stamp), with time_boot_ms ==
   round(t * 1000), on the offboard link (the link to 14540+k). The autopilot validates it (as
   in real time); either kind is a setpoint here, stamped, advanced and answered alike.
3. If accepted and the vehicle is armed, the autopilot advances exactly one outer period
   (inner_rate/outer_rate inner steps: the setpoint is applied at the outer tick, then the
   inner loop runs), so t becomes t + 1/outer_rate. Disarmed, the vehicle is frozen and t does
   not move: setpoints stamped t can be streamed before engagement.
4. In both cases it immediately replies, to the sender, LOCAL_POSITION_NED then
   ATTITUDE_QUATERNION (one datagram) stamped with the (new) time_boot_ms. The agent waits for
   the ATTITUDE_QUATERNION stamped with the time it expects, then computes the next step.
5. A setpoint whose time_boot_ms is not the current sim time (duplicate, stale, ahead) is
   counted and dropped, and does not advance anything (no reply either). So is an invalid one
   (NaN, bad quaternion, thrust outside 0..1: sim/setpoints.py). A setpoint (or tick) stamped
   with the step already applied (its reply was lost) gets the same reply again.
6. Engagement without a hold transient: send one setpoint (or more) at t = 0
   (disarmed), select OFFBOARD (MAV_CMD_DO_SET_MODE), arm (MAV_CMD_COMPONENT_ARM_DISARM), then
   send the setpoint for t = 0: the first outer period integrates it, as the reference
   simulator's step 0 does. The sim time of the engagement is recorded (state log,
   ``Autopilot.engaged_at_s``).
A vehicle without an agent keeps to the swarm's clock by ticks (MAV_CMD_USER_1, param1 the
time_boot_ms it is sent at): one outer period with no setpoint, armed or not, answered as a
setpoint is, then acknowledged. GCS links never hold the lockstep: commands, params and
telemetry work at any time, but setpoints and ticks from a GCS link are refused. Offboard loss
counts sim time, so in lockstep it cannot fire while the agent drives the clock.
"""
from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from bridge.mavlink.link import LOCKSTEP_TICK, Link

NOW, APPLIED = "now", "applied"  # what a stamp says: the current step, or the step already applied


class LockstepHandshake:
    """The checks of each setpoint's and tick's stamp, the advance of one outer period, and
    the reply, for one AutopilotNode (its core, links, rejections, state reply and stats)."""

    def __init__(self, node) -> None:
        self.node = node
        self._applied_from_ms: int | None = None  # the stamp of the last period applied

    def stamp(self, link: Link, stamp_ms: int, what: str) -> str | None:
        """NOW for a setpoint (or tick) stamped with the current time, which may advance the
        clock; for one stamped with the step already applied (the agent sent it again: its reply
        was lost), the same reply again and APPLIED; else refused, None."""
        node, core = self.node, self.node.core
        if link is not node.offboard_link:
            node.reject(f"{what} from GCS link in lockstep")
            return None
        if stamp_ms == core.time_boot_ms:
            return NOW
        if stamp_ms == self._applied_from_ms:
            node.stats.resent_replies += 1
            node.send_state(link)
            return APPLIED
        node.reject(f"stale lockstep {what}", f"{stamp_ms} ms at {core.time_boot_ms} ms")
        return None

    def advance(self) -> None:
        core = self.node.core
        self._applied_from_ms = core.time_boot_ms
        core.step(core.steps_per_outer)
        self.node.stats.lockstep_advances += 1

    def setpoint_accepted(self, link: Link) -> None:
        """A setpoint of the current step was accepted: the step (if armed), then the reply."""
        if self.node.core.armed:
            self.advance()
        self.node.flush_events()
        self.node.send_state(link)

    def on_tick(self, link: Link, m) -> None:
        """A lockstep tick (LOCKSTEP_TICK) addressed to this vehicle: one outer period, armed or
        not (the clock of a vehicle without an agent goes on), the reply, then the ack."""
        node = self.node
        stamp = m.param1
        if not math.isfinite(stamp):
            node.reject("non-finite command param", str(LOCKSTEP_TICK))
            return
        if self.stamp(link, int(round(stamp)), "tick") == NOW:
            self.advance()
            node.flush_events()
            node.send_state(link)
        link.send(link.mav.command_ack_encode(LOCKSTEP_TICK, mavlink.MAV_RESULT_ACCEPTED, 0, 0,
                                              m.get_srcSystem(), m.get_srcComponent()))
