"""The controller interface (agents/controller.py) in process: the paper's follower and leader
through it give the same runs bit for bit; a user's controller gets its trusted neighbours'
step k-1 messages, its payload travels in the bus's envelope, its acceleration goes through the
shared (34), it is held when no neighbour is trusted; bad classes are refused or reported with
the vehicle, the step and the traceback; the scenario's [controller] entry and the command line
name classes; the example forms the paper's formation in the reference simulator."""
from __future__ import annotations

import dataclasses
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest

from agents.controller import (Acceleration, AttitudeThrust, ControllerContext, ControllerError,
                               check_controller_class)
from agents.hosted_controller import HostedController
from agents.follower import FollowerCore
from agents.frames import rotation_from_euler
from agents.messages import EstimateMessage
from agents.thrust_attitude import desired_thrust_attitude, limit_command
from bridge.api import run_config
from bridge.cli import main as formation
from bridge.scenario.controller_loader import ControllerLoadError, load_class, parse_param
from bridge.bus.wire import PAYLOAD_SIZE, PLAN_MAX, VALUE_MAX, decode_estimate, encode_estimate
from bridge.scenario.overrides import apply_overrides
from bridge.scenario.reader import load_scenario, parse_scenario
from bridge.scenario.writer import scenario_toml
from sim.controllers import PaperFollower, PaperLeader, build_controller, controller_context
from sim.reference import ReferenceSimulator
from sim.scenario import ControllerChoice, ControllerEntry, ScenarioError

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = f"{ROOT / 'examples' / 'linear_consensus.py'}:LinearConsensus"
HERE = f"{Path(__file__).resolve()}"


@pytest.fixture(scope="module")
def paper():
    return load_scenario("paper").with_overrides(profile="realistic")


def _with(s, cls, params=None):
    return s.with_overrides(controller=ControllerEntry(f"{HERE}:{cls.__name__}", cls, dict(params or {})))


def _same_records(a, b) -> None:
    for name in ("p_m", "v_mps", "att_rad", "att_d_rad", "thrust_n", "saturated", "p_est_m", "v_est_mps",
                 "leader_p_m"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


# -- the paper's controllers are implementations of the interface -------------------------------

def test_the_default_controllers_are_the_papers_built_from_a_context(paper):
    s = paper.with_overrides(leader_kind="vehicle")
    assert type(build_controller(s, 0)) is PaperLeader
    assert all(type(build_controller(s, k)) is PaperFollower for k in (1, 2, 3))
    assert check_controller_class(PaperFollower) == [] and check_controller_class(PaperLeader) == []
    f = s.vehicle(2)  # built as the reference simulator and the agents built the follower before the interface
    before = FollowerCore(2, s.graph.neighbours(2), s.offsets(), f.nominal, s.observer, s.position, s.profile,
                          s.yaw_d_rad, f.observer_p0_m, f.observer_v0_mps, s.predict_neighbours,
                          1.0 / s.outer_rate_hz, s.exchange)
    now = build_controller(s, 2)
    for name in ("_c", "_nbc", "_state", "_rows", "_plans", "_memory", "_pipe"):
        np.testing.assert_array_equal(getattr(now, name), getattr(before, name), err_msg=name)


@pytest.mark.parametrize("profile, leader, exchange", [("ideal", "virtual", "jacobi"),
                                                       ("realistic", "vehicle", "pipelined")])
def test_the_papers_follower_named_with_controller_gives_the_same_run_bit_for_bit(profile, leader, exchange):
    s = load_scenario("paper").with_overrides(profile=profile, leader_kind=leader, exchange=exchange)
    named = apply_overrides(s, {"controller": "sim.controllers:PaperFollower"})
    assert named.controllers.default.cls is PaperFollower
    _same_records(ReferenceSimulator(s).run(1.0), ReferenceSimulator(named).run(1.0))


def test_outer_step_is_step_with_the_attitude(paper):
    ctx = controller_context(paper, 1)
    a, b = PaperFollower(ctx), PaperFollower(ctx)
    inbox = {j: EstimateMessage(j, -1, 0.0, *(np.full(3, 0.1 * j),) * 7) for j in (0, 2, 3)}
    p, v = np.array([0.8, 0.0, -5.0]), np.array([0.0, 0.1, 0.0])
    for k in range(3):
        x, y = a.step(k, k * 0.004, p, v, inbox, 0.5), b.outer_step(k, k * 0.004, p, v, (0.3, 0.5, -0.2), inbox)
        assert x.message == y.message and x.thrust_n == y.thrust_n
        np.testing.assert_array_equal(x.att_d_rad, y.att_d_rad)


# -- a user's controller ------------------------------------------------------------------------

class Recorder:
    """Publishes (label, k) as its payload and checks what it reads: only trusted graph
    neighbours, all of step k - 1, their payloads as sent."""

    payload_size = 2
    seen: dict = {}

    def __init__(self, ctx: ControllerContext) -> None:
        self.label = ctx.label
        self.graph = set(ctx.neighbours)
        Recorder.seen[self.label] = []

    def initial_payload(self, t_s, p_m, v_mps):
        return (float(self.label), -1.0)

    def outer_step(self, k, t_s, p_m, v_mps, att_rad, inbox):
        assert set(inbox) == self.graph  # no fault: every graph neighbour, no one else
        for j, msg in inbox.items():
            assert msg.step == k - 1
            if j != 0:
                assert msg.payload == (float(j), float(k - 1))
        Recorder.seen[self.label].append((k, p_m.copy(), att_rad.copy()))
        assert not p_m.flags.writeable
        return Acceleration((0.0, 0.0, 0.0), payload=(float(self.label), float(k)))


def test_a_controller_gets_its_neighbours_step_k_minus_1_messages_and_payloads(paper):
    rec = ReferenceSimulator(_with(paper, Recorder)).run(0.1)
    assert [k for k, _, _ in Recorder.seen[2]] == list(range(26))
    np.testing.assert_array_equal(Recorder.seen[2][5][1], rec.p_m[5, 1])  # its own vehicle's position at t_k
    np.testing.assert_array_equal(Recorder.seen[2][5][2], rec.att_rad[5, 1])


def test_the_payload_travels_in_the_bus_envelope():
    msg = EstimateMessage.from_flat(2, 7, 0.028, tuple(float(i) for i in range(21)), None, (1.5, -2.0, 3.25))
    data = encode_estimate(msg)
    assert len(data) > PAYLOAD_SIZE and data[3] == 2  # version 2: the envelope with a payload
    assert decode_estimate(data, 2).payload == (1.5, -2.0, 3.25)


def test_the_interface_bounds_are_the_envelopes():
    from agents.controller import PAYLOAD_MAX, PAYLOAD_VALUE_MAX
    assert (PAYLOAD_MAX, PAYLOAD_VALUE_MAX) == (PLAN_MAX, VALUE_MAX)


class Fixed:
    """Returns the command in params."""

    def __init__(self, ctx):
        self.cmd = ctx.params["cmd"]

    def outer_step(self, k, t_s, p_m, v_mps, att_rad, inbox):
        return self.cmd


def _hosted(paper, cmd, label=2):
    ctx = controller_context(paper, label, {"cmd": cmd})
    return HostedController(Fixed, ctx, "test:Fixed"), ctx


def test_an_acceleration_goes_through_the_shared_34_with_gravity_drag_and_limits(paper):
    a = np.array([1.0, -2.0, 0.5])
    host, ctx = _hosted(paper, Acceleration(a))
    p, v, att = np.array([1.0, 2.0, 3.0]), np.array([0.5, -0.2, 0.1]), (0.0, 0.4, 0.0)
    inbox = {1: EstimateMessage(1, 0, 0.0, *(np.zeros(3),) * 7)}
    out = host.outer_step(1, 0.004, p, v, att, inbox)
    m = ctx.model
    u = a + np.array(m.drag_per_s) * v + np.array([0.0, 0.0, m.gravity_mps2])
    u_lim, saturated = limit_command(u, ctx.profile, m.gravity_mps2)
    thrust, att_d = desired_thrust_attitude(u_lim, ctx.yaw_d_rad, m.mass_kg, 0.4)
    assert out.thrust_n == pytest.approx(thrust) and out.saturated == saturated
    np.testing.assert_allclose(out.att_d_rad, att_d)
    np.testing.assert_allclose(out.message.a_mps2, u_lim - np.array(m.drag_per_s) * v - [0, 0, m.gravity_mps2])
    np.testing.assert_allclose(out.message.p_est_m, p - paper.offsets()[2])  # no estimate: where p puts the leader


def test_an_attitude_thrust_setpoint_is_sent_as_is_and_its_acceleration_published(paper):
    u = np.array([1.0, 2.0, 11.0])
    thrust, att_d = desired_thrust_attitude(u, 0.0, 1.0, 0.0)
    host, ctx = _hosted(paper, AttitudeThrust(att_d, thrust))
    out = host.outer_step(1, 0.004, np.zeros(3), np.zeros(3), (0.0, 0.0, 0.0),
                          {1: EstimateMessage(1, 0, 0.0, *(np.zeros(3),) * 7)})
    assert out.thrust_n == thrust
    np.testing.assert_array_equal(out.att_d_rad, att_d)
    np.testing.assert_allclose(rotation_from_euler(att_d)[:, 2] * thrust, u)  # (34) inverted: the same u
    np.testing.assert_allclose(out.message.a_mps2, u - [0, 0, ctx.model.gravity_mps2], atol=1e-12)


def test_with_no_trusted_neighbour_the_vehicle_holds_and_the_controller_is_not_called(paper):
    class Counts(Fixed):
        calls = 0

        def outer_step(self, *args):
            Counts.calls += 1
            return Acceleration((5.0, 0.0, 0.0))
    ctx = controller_context(paper, 2, {"cmd": None})
    host = HostedController(Counts, ctx, "test:Counts")
    p = np.array([1.0, 2.0, 3.0])
    at_rest = host.outer_step(0, 0.0, p, np.zeros(3), (0.0, 0.0, 0.0), {})
    assert Counts.calls == 0 and host.holding
    assert at_rest.thrust_n == pytest.approx(ctx.model.weight_n) and np.allclose(at_rest.att_d_rad, 0.0)
    off = host.outer_step(1, 0.004, p + [0.5, 0, 0], np.zeros(3), (0.0, 0.0, 0.0), {})
    assert off.u_mps2[0] < 0.0  # pulled back to where it started holding
    host.outer_step(2, 0.008, p, np.zeros(3), (0.0, 0.0, 0.0), {1: EstimateMessage(1, 1, 0.004, *(np.zeros(3),) * 7)})
    assert Counts.calls == 1 and not host.holding


@pytest.mark.parametrize("cmd, says", [
    ((1.0, 2.0, 3.0), "must return Acceleration, AttitudeThrust, Velocity, Position or OuterOutput, got tuple"),
    (Acceleration((1.0, 2.0)), "a_mps2 must be 3 numbers, got shape (2,)"),
    (Acceleration((1.0, math.nan, 0.0)), "a_mps2 must be finite"),
    (AttitudeThrust((0.0, 0.0, 0.0), -1.0), "thrust_n must be finite and >= 0"),
    (Acceleration((0.0, 0.0, 0.0), payload=(1.0,)), "payload has 1 values, payload_size says 0"),
])
def test_a_wrong_return_is_reported_with_the_vehicle_and_the_step(paper, cmd, says):
    host, _ = _hosted(paper, cmd, label=3)
    with pytest.raises(ControllerError) as err:
        host.outer_step(17, 0.068, np.zeros(3), np.zeros(3), (0.0, 0.0, 0.0),
                        {1: EstimateMessage(1, 16, 0.064, *(np.zeros(3),) * 7)})
    assert "vehicle 3, step 17 (t = 0.068 s)" in str(err.value) and says in str(err.value)


class RaisesAtStep:
    def __init__(self, ctx):
        self.label = ctx.label

    def outer_step(self, k, t_s, p_m, v_mps, att_rad, inbox):
        if self.label == 2 and k == 5:
            return 1 / 0
        return Acceleration((0.0, 0.0, 0.0))


def test_an_exception_in_a_step_names_the_vehicle_the_step_and_the_traceback(paper):
    with pytest.raises(ControllerError) as err:
        ReferenceSimulator(_with(paper, RaisesAtStep)).run(0.1)
    text = str(err.value)
    assert "vehicle 2, step 5 (t = 0.020 s): outer_step raised ZeroDivisionError" in text
    assert "Traceback" in text and "test_controller_interface.py" in text and "return 1 / 0" in text
    assert (err.value.label, err.value.step) == (2, 5)


class NoStep:
    def __init__(self, ctx):
        pass


class WrongArity:
    def __init__(self, ctx):
        pass

    def outer_step(self, k, t_s, p_m, v_mps, inbox):
        return Acceleration((0, 0, 0))


class NoContext:
    def outer_step(self, k, t_s, p_m, v_mps, att_rad, inbox):
        return Acceleration((0, 0, 0))


@pytest.mark.parametrize("name, says", [
    ("NoStep", "has no method outer_step(k, t_s, p_m, v_mps, att_rad, inbox)"),
    ("WrongArity", "does not take (self, k, t_s, p_m, v_mps, att_rad, inbox)"),
    ("NoContext", "has no constructor taking a ControllerContext"),
    ("Nowhere", "has no 'Nowhere'"),
])
def test_a_class_that_is_not_a_controller_is_refused_when_named(name, says):
    with pytest.raises(ControllerLoadError) as err:
        load_class(f"{HERE}:{name}")
    assert says in str(err.value) and name in str(err.value)


def test_a_reference_that_names_nothing_is_refused():
    for ref, says in (("no_such_module_xyz:C", "no module named 'no_such_module_xyz'"),
                      ("/nowhere/c.py:C", "no such file /nowhere/c.py"), ("justaname", "want MODULE:CLASS")):
        with pytest.raises(ControllerLoadError, match=None) as err:
            load_class(ref)
        assert says in str(err.value)


def test_a_constructor_that_raises_is_reported_with_the_vehicle(paper):
    class Breaks:
        def __init__(self, ctx):
            raise RuntimeError("no gains")

        def outer_step(self, k, t_s, p_m, v_mps, att_rad, inbox):
            pass
    with pytest.raises(ControllerError, match=r"vehicle 1: the constructor raised RuntimeError: no gains"):
        build_controller(_with(paper, Breaks), 1)


# -- naming a class: the scenario's [controller] entry, the command line ------------------------------

def _paper_doc() -> dict:
    return tomllib.loads((ROOT / "bridge" / "scenario" / "builtin" / "paper.toml").read_text())


def test_a_scenario_controller_entry_chooses_classes_per_vehicle_and_round_trips(tmp_path):
    doc = _paper_doc()
    (tmp_path / "ctl").mkdir()
    (tmp_path / "ctl" / "mine.py").write_text((ROOT / "examples" / "linear_consensus.py").read_text())
    doc["controller"] = {"class": "ctl/mine.py:LinearConsensus", "params": {"kp": 3.0, "kv": 5.0},
                         "vehicles": [{"label": 2, "class": "sim.controllers:PaperFollower"}]}
    s = parse_scenario(doc, tmp_path)
    assert s.controllers.for_label(1).ref == f"{tmp_path / 'ctl' / 'mine.py'}:LinearConsensus"  # from the file's dir
    assert s.controllers.for_label(1).params == {"kp": 3.0, "kv": 5.0}
    assert s.controllers.for_label(2).cls is PaperFollower
    assert type(build_controller(s, 2)) is PaperFollower and type(build_controller(s, 3)) is HostedController
    assert build_controller(s, 3).controller.kp == 3.0
    again = parse_scenario(tomllib.loads(scenario_toml(s)))
    assert again.controllers == s.controllers


@pytest.mark.parametrize("entry, says", [
    ({"class": "sim.controllers:PaperFollower", "gains": 1}, "unknown key(s) controller.gains"),
    ({"vehicles": [{"label": 0, "class": "sim.controllers:PaperFollower"}]}, "controller.vehicles[0].label must be"),
    ({"params": {"kp": 1.0}}, "controller.params needs controller.class"),
    ({"class": "sim.controllers:NoSuch"}, "sim.controllers has no 'NoSuch'"),
])
def test_a_bad_controller_entry_is_refused_with_its_field(entry, says):
    doc = _paper_doc()
    doc["controller"] = entry
    with pytest.raises(ControllerLoadError) as err:
        parse_scenario(doc)
    assert says in str(err.value)


def test_python_api_keywords_map_to_the_run_commands_options():
    cfg = run_config("paper", True, {"duration_s": 3, "fault": ["t=1 kill agent 2"], "no_gcs": True,
                                     "outer_rate_hz": 100.0, "wind_mps": 2.0, "controller": EXAMPLE,
                                     "controller_param": ["kp=2"], "port_base": 0, "leader_kind": "vehicle"})
    assert (cfg.lockstep, cfg.duration_s, cfg.fault, cfg.no_gcs, cfg.outer_rate_hz, cfg.disturbances) == \
        (True, 3.0, ("t=1 kill agent 2",), True, 100.0, {"wind_mps": 2.0})
    assert (cfg.controller, cfg.controller_param, cfg.port_base, cfg.leader_kind) == (EXAMPLE, ("kp=2",), 0, "vehicle")
    with pytest.raises(ValueError, match="durashun: unknown option"):
        run_config("paper", True, {"durashun": 3})
    with pytest.raises(ValueError, match="leader_kind: must be one of virtual, vehicle"):
        run_config("paper", True, {"leader": "boss"})


def test_simulate_refuses_a_bad_controller_and_reports_a_failing_step(capsys):
    assert formation(["simulate", "paper", "--controller", "agents.messages:EstimateMessage"]) == 2
    assert "is not a controller" in capsys.readouterr().err
    assert formation(["simulate", "paper", "--duration", "0.1", "--controller", f"{HERE}:RaisesAtStep"]) == 1
    err = capsys.readouterr().err
    assert "vehicle 2, step 5" in err and "ZeroDivisionError" in err


def test_the_example_forms_the_papers_formation_in_the_reference_simulator(capsys):
    assert formation(["simulate", "paper", "--profile", "realistic", "--duration", "6", "--no-bounds", "--json",
                      "--controller", EXAMPLE]) == 0
    summary = json.loads(capsys.readouterr().out)
    for label in ("1", "2", "3"):
        assert max(summary["formation_settling_s"][label][:3]) < 6.0  # inside 1 cm, and stays
        assert summary["final_position_error_m"][label] < 0.01


def test_a_mix_the_pipelined_exchange_cannot_run_is_refused(paper):
    s = dataclasses.replace(paper.with_overrides(exchange="pipelined"), controllers=ControllerChoice(
        per_vehicle={3: ControllerEntry(EXAMPLE, load_class(EXAMPLE)[1], {})}))
    with pytest.raises(ScenarioError, match=r"follower 1 runs the paper's pipelined exchange.*\[3\] run other"):
        ReferenceSimulator(s)


def test_controller_params_from_the_command_line():
    assert [parse_param(t) for t in ("kp=4", "mode=fast", "on=true", "n=-2.5e-1")] == \
        [("kp", 4.0), ("mode", "fast"), ("on", True), ("n", -0.25)]
    for bad in ("kp", "=3", "kp=nan"):
        with pytest.raises(ControllerLoadError):
            parse_param(bad)
    s = apply_overrides(load_scenario("paper"), {"controller": EXAMPLE, "controller_param": ["kp=2", "kv=3"]})
    assert s.controllers.default.params == {"kp": 2.0, "kv": 3.0}
    assert build_controller(s, 1).controller.kp == 2.0
