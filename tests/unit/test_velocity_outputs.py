"""A controller's Velocity and Position outputs (agents/controller.py): the host turns them into
position targets (yaw psi_d unless given, the message's acceleration zero, bad values refused
with the vehicle and the step); the agent's link sends them as SET_POSITION_TARGET_LOCAL_NED
that the autopilot reads back to the same target; the reference simulator flies them as the
autopilot core flies that message; the velocity example forms swarm16 in the reference."""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from agents.controller import Position, Velocity
from agents.hosted_controller import TargetOutput
from bridge.cli import main as formation
from bridge.cli.autopilot import build_core
from bridge.mavlink.offboard import OffboardLink
from bridge.mavlink.position_target import (IGNORE_ACCELERATION, IGNORE_POSITION, IGNORE_VELOCITY, IGNORE_YAW_RATE,
                                            local_ned_setpoint, vehicle_now)
from bridge.scenario.reader import load_scenario
from sim.controllers import build_controller
from sim.modes import Mode
from sim.reference import ReferenceSimulator
from sim.scenario import ControllerEntry

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = f"{ROOT / 'examples' / 'velocity_consensus.py'}:VelocityConsensus"
HERE = f"{Path(__file__).resolve()}"
NAN = math.nan
SECONDS = 1.5  # of the autopilot-core comparison: 375 steps of swarm16's 250 Hz


def velocity_at(t_s: float) -> tuple[float, float, float]:
    """The open-loop velocity of ``Scripted``: a function of time alone."""
    return (math.sin(t_s), math.cos(2.0 * t_s), 0.5 - 0.2 * t_s)


class Scripted:
    """Flies ``velocity_at(t)`` at yaw 0.3 rad (param "kind": "velocity"), or the position a
    metre east of where it starts with that velocity as feed-forward ("position")."""

    def __init__(self, ctx):
        self.kind = ctx.params.get("kind", "velocity")
        self.start = None

    def outer_step(self, k, t_s, p_m, v_mps, att_rad, inbox):
        if self.kind == "velocity":
            return Velocity(velocity_at(t_s), yaw_rad=0.3)
        if self.start is None:
            self.start = np.array(p_m) + (1.0, 0.0, 0.5)
        return Position(self.start, v_mps=(0.0, 0.0, 0.0))


class Returns:
    """Returns the output in ctx.params["output"] (the tests' bad values)."""

    def __init__(self, ctx):
        self.output = ctx.params["output"]

    def outer_step(self, k, t_s, p_m, v_mps, att_rad, inbox):
        return self.output


@pytest.fixture(scope="module")
def swarm16():
    return load_scenario("swarm16")


def _with(s, cls, params=None):
    return s.with_overrides(controller=ControllerEntry(f"{HERE}:{cls.__name__}", cls, dict(params or {})))


def _step(s, label=1, k=0):
    core = build_controller(s, label)
    v = s.vehicle(label)
    inbox = {j: build_controller(s, 0).message(-1, 0.0) if j == 0 else
             build_controller(s, j).initial_message(0.0, s.vehicle(j).initial.p_enu_m, np.zeros(3))
             for j in core.neighbour_labels}
    return core.outer_step(k, 0.0, v.initial.p_enu_m, v.initial.v_enu_mps, v.initial.att_rad, inbox)


def test_a_velocity_becomes_a_position_target_at_psi_d_and_publishes_no_acceleration(swarm16):
    out = _step(_with(swarm16, Returns, {"output": Velocity((1.0, -2.0, 0.5))}))
    assert isinstance(out, TargetOutput)
    assert out.target.v_enu_mps == (1.0, -2.0, 0.5) and all(map(math.isnan, out.target.p_enu_m))
    assert out.target.yaw_rad == swarm16.yaw_d_rad
    assert math.isnan(out.thrust_n) and np.isnan(out.att_d_rad).all() and not out.saturated
    assert tuple(out.message.a_mps2) == (0.0, 0.0, 0.0)
    out = _step(_with(swarm16, Returns, {"output": Position((1.0, 2.0, 3.0), yaw_rad=-0.5)}))
    assert out.target.p_enu_m == (1.0, 2.0, 3.0) and all(map(math.isnan, out.target.v_enu_mps))
    assert out.target.yaw_rad == -0.5


@pytest.mark.parametrize("output, says", [
    (Velocity((1.0, NAN, 0.0)), "v_mps must be finite"),
    (Velocity((1.0, 0.0)), "v_mps must be 3 numbers"),
    (Velocity((1.0, 0.0, 0.0), yaw_rad=math.inf), "yaw_rad must be finite"),
    (Position((0.0, 0.0, 1.0), v_mps=(0.0, NAN, 0.0)), "v_mps must be finite"),
    (Position("here"), "p_m must be 3 numbers"),
    (Position((0.0, 0.0, 1e39)), "p_m must be within +-1e+07"),
])
def test_a_bad_velocity_or_position_is_reported_with_the_vehicle_and_the_step(swarm16, output, says):
    with pytest.raises(Exception) as err:
        _step(_with(swarm16, Returns, {"output": output}), k=7)
    assert "vehicle 1, step 7" in str(err.value) and says in str(err.value)


class _Capture:
    def __init__(self):
        self.packets = []

    def write(self, buf):
        self.packets.append(bytes(buf))


def _sent(link: OffboardLink, *args):
    cap = _Capture()
    link.mav = mavlink.MAVLink(cap, srcSystem=2, srcComponent=191)
    link.send_position_target(*args)
    return mavlink.MAVLink(None).parse_char(cap.packets[-1])


@pytest.mark.parametrize("p, v, mask", [
    ((NAN, NAN, NAN), (1.0, -2.0, 0.5), IGNORE_POSITION | IGNORE_ACCELERATION | IGNORE_YAW_RATE),
    ((3.0, 4.0, 5.0), (NAN, NAN, NAN), IGNORE_VELOCITY | IGNORE_ACCELERATION | IGNORE_YAW_RATE),
    ((3.0, 4.0, 5.0), (0.25, 0.0, -1.0), IGNORE_ACCELERATION | IGNORE_YAW_RATE),
])
def test_the_link_sends_local_ned_that_the_autopilot_reads_back_to_the_same_target(p, v, mask):
    link = OffboardLink(0, 1)
    link.origin_enu_m = (1.0, -1.0, 2.0)  # the vehicle's local origin in the swarm's frame
    m = _sent(link, 4000, p, v, 0.3)
    assert (m.get_type(), m.time_boot_ms, m.coordinate_frame, m.type_mask) == (
        "SET_POSITION_TARGET_LOCAL_NED", 4000, mavlink.MAV_FRAME_LOCAL_NED, mask)
    sp = local_ned_setpoint(m, vehicle_now((0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0))
    local = [c - o for c, o in zip(p, link.origin_enu_m)]
    np.testing.assert_allclose(sp.p_enu_m, local, rtol=1e-7)  # float32 on the wire; NaN where ignored
    np.testing.assert_allclose(sp.v_enu_mps, v, rtol=1e-7)
    assert sp.yaw_rad == pytest.approx(0.3, abs=1e-7) and all(map(math.isnan, sp.a_enu_mps2))


def test_the_link_refuses_a_target_it_cannot_send():
    link = OffboardLink(0, 1)
    for p, v, says in (((1.0, NAN, 0.0), (NAN,) * 3, "position"), ((NAN,) * 3, (NAN,) * 3, "neither")):
        with pytest.raises(ValueError, match=says):
            _sent(link, 0, p, v, 0.0)


@pytest.mark.parametrize("kind", ["velocity", "position"])
def test_the_reference_flies_a_target_as_the_autopilot_core_flies_the_message_the_agent_sends(swarm16, kind):
    """The reference simulator against vehicle 1's autopilot core (bridge/cli/autopilot.py's),
    given the SET_POSITION_TARGET_LOCAL_NED the agent's link sends, engaged as in lockstep:
    they differ by the float32 rounding of the message only."""
    s = _with(swarm16, Scripted, {"kind": kind}).with_overrides(duration_s=SECONDS)
    ref = ReferenceSimulator(s).run(SECONDS)
    ctl = build_controller(s, 1)
    ap = build_core(s, 1, lockstep=True)
    link = OffboardLink(0, 0)
    n = len(ref.t_s)
    p = np.zeros((n, 3))
    engaged = False
    for k in range(n):
        t = k * ap.dt_s * ap.steps_per_outer
        st = ap.measured_state
        p[k] = ap.state.p_enu_m
        out = ctl.outer_step(k, t, st.p_enu_m, st.v_enu_mps, st.att_rad, {0: None})
        m = _sent(link, ap.time_boot_ms, out.target.p_enu_m, out.target.v_enu_mps, out.target.yaw_rad)
        sp = local_ned_setpoint(m, vehicle_now(st.p_enu_m, st.att_rad, (0.0, 0.0, 0.0), 0.0))
        assert ap.offer_position_setpoint(sp) is None
        if not engaged:
            assert ap.request_mode(Mode.OFFBOARD) is None and ap.arm() is None
            engaged = True
        ap.step(ap.steps_per_outer)
    i = ref.labels.index(1)
    assert np.abs(p - ref.p_m[:, i]).max() < 1e-7
    moved = np.linalg.norm(ref.p_m[-1, i] - ref.p_m[0, i])
    assert moved > 0.5  # it flew somewhere: not a comparison of two vehicles at rest


def test_the_velocity_example_forms_swarm16_in_the_reference_simulator(capsys):
    assert formation(["simulate", "swarm16", "--duration", "6", "--no-bounds", "--json",
                      "--controller", EXAMPLE]) == 0
    summary = json.loads(capsys.readouterr().out)
    final = summary["final_position_error_m"]
    assert len(final) == 16 and max(final.values()) < 0.15  # from up to 3.2 m at t = 0
