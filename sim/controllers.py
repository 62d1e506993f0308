"""Each agent's controller, built from the scenario (the controller interface: agents/controller.py).

``build_controller(scenario, label)`` is the one place that decides what an agent steps, for the
agent processes (bridge/nodes/agent.py) and the reference simulator alike: the virtual
leader's trajectory (``VirtualLeader``, no vehicle, not a controller), the paper's flown leader
(``PaperLeader``), and for each follower the class the scenario's ``controllers`` choose for it
(``[controller]``, ``--controller``), else the paper's follower (``PaperFollower``). A class that
makes its own messages (it defines ``initial_message``, as the paper's do) is stepped directly;
any other is hosted by ``agents.hosted_controller.HostedController``.
"""
from __future__ import annotations

import traceback

from agents.controller import ControllerContext, ControllerError, check_controller_class
from agents.hosted_controller import HostedController
from agents.follower import FollowerCore
from agents.leader import LeaderVehicleCore, VirtualLeader
from sim.scenario import Scenario, ScenarioError


def controller_context(s: Scenario, label: int, params: dict | None = None) -> ControllerContext:
    """What the controller of vehicle ``label`` is built with."""
    v = s.vehicle(label)
    neighbours = s.graph.neighbours(label) if label != 0 else {}
    estimate0 = (v.observer_p0_m, v.observer_v0_mps) if label != 0 else (v.initial.p_enu_m, v.initial.v_enu_mps)
    return ControllerContext(label, neighbours, s.offsets(), 1.0 / s.outer_rate_hz, v.nominal, s.profile, s.yaw_d_rad,
                             s.position, dict(params or {}), estimate0, s)


class PaperFollower(FollowerCore):
    """The paper's follower (agents/follower.py): observer (10)-(12), position law (19)-(21), limits,
    (34), with the scenario's gains, initial estimate (Table 4) and observer exchange."""

    def __init__(self, ctx: ControllerContext) -> None:
        s = ctx.scenario
        p0, v0 = ctx.leader_estimate0
        super().__init__(ctx.label, ctx.neighbours, ctx.offsets_m, ctx.model, s.observer, s.position, ctx.profile,
                         ctx.yaw_d_rad, p0, v0, s.predict_neighbours, ctx.dt_s, s.exchange)


class PaperLeader(LeaderVehicleCore):
    """The paper's leader flown on its own vehicle along the scenario's trajectory (agents/leader.py)."""

    def __init__(self, ctx: ControllerContext) -> None:
        s = ctx.scenario
        super().__init__(s.trajectory, ctx.model, ctx.position, ctx.profile, ctx.yaw_d_rad)


def build_controller(s: Scenario, label: int):
    """The controller agent ``label`` steps (the module docstring). Raises ControllerError (the
    vehicle named) when a user's class cannot be built."""
    if label == 0:
        if s.leader_kind == "virtual":
            return VirtualLeader(s.trajectory)
        return PaperLeader(controller_context(s, 0))
    entry = s.controllers.for_label(label)
    if entry is None:
        return PaperFollower(controller_context(s, label))
    problems = check_controller_class(entry.cls, entry.ref)
    if problems:
        raise ControllerError(label, None, None, entry.ref, "; ".join(problems))
    ctx = controller_context(s, label, entry.params)
    if callable(getattr(entry.cls, "initial_message", None)):  # it makes its own messages
        try:
            return entry.cls(ctx)
        except Exception as exc:
            raise ControllerError(label, None, None, entry.ref, f"the constructor raised {type(exc).__name__}: {exc}",
                                  traceback.format_exc()) from exc
    return HostedController(entry.cls, ctx, entry.ref)


def build_controllers(s: Scenario) -> dict:
    """Every agent's controller, by label (``build_controller``); a mix the paper's pipelined
    exchange cannot run (it reads its follower neighbours' plans) is refused (ScenarioError)."""
    cores = {label: build_controller(s, label) for label in s.labels}
    if s.exchange.kind == "pipelined":
        for label, core in cores.items():
            if label != 0 and isinstance(core, FollowerCore):
                odd = [j for j in core.neighbour_labels if j != 0 and not isinstance(cores[j], FollowerCore)]
                if odd:
                    raise ScenarioError(f"follower {label} runs the paper's pipelined exchange, which needs the plans of "
                                        f"its follower neighbours, but {odd} run other controllers")
    return cores
