"""Scenario files (TOML): reading and validation into the scenario model (sim/scenario.py).

A scenario is a built-in name (bridge/scenario/catalogue.py) or a path. Every problem raises
``ScenarioError`` naming the field (``followers[2].position_m``): unknown keys, wrong lengths,
non-positive masses, unknown profiles, a graph that breaks Assumptions 1-2.
``bridge/scenario/builtin/paper.toml`` documents every field. A key left out takes the default
of the dataclass it fills (the gains', the origin's, the wind's, the Scenario's own), except for
the file defaults named below.

``[vehicle]`` (and a vehicle's own ``vehicle`` table) is the controller's model; ``[plant]``
(and a vehicle's ``plant`` table, key by key over it) is where the truth differs from it, as a
ratio or an absolute value; ``[disturbance]`` is the wind and the seed, and
``[disturbance.sensor]`` (and a vehicle's ``sensor`` table) the noise on what autopilots report
(bridge/scenario/vehicles.py). ``[mission]`` is the leader's mission (bridge/scenario/mission_table.py;
a QGroundControl .plan: plan_file.py), the leader then placed by ``[leader] position_m``. Writing: bridge/scenario/writer.py; the command line's options:
bridge/scenario/overrides.py.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np

from agents.attitude import AttitudeGains
from agents.differentiator import DifferentiatorParams
from agents.graph import Graph, GraphError
from agents.leader import Helix
from agents.observer import EXCHANGES, ObserverExchange, ObserverGains
from agents.position import PositionGains
from agents.thrust_attitude import IDEAL, REALISTIC, ActuatorProfile
from bridge.scenario.catalogue import SUFFIX, builtin_names, builtin_text
from bridge.scenario.controller_loader import parse_controller_table
from bridge.scenario.mission_table import parse_mission
from bridge.scenario.table import Table
from bridge.scenario.vehicles import plant_truth, plant_values, sensor_noise, sensor_values, vehicle_params
from sim.dryden import ALTITUDE_RANGE_M, TURBULENCE_LEVELS
from sim.faults import TARGETS, VERBS, Fault, FaultError
from sim.network import CHANNEL_KEYS, ChannelSpec, NetworkModel, Partition
from sim.scenario import (
    LEADER_KINDS, ControllerChoice, Disturbance, FollowerSpec, GeodeticOrigin, Scenario, ScenarioError, VehicleSpec,
    check_rates,
)
from sim.vehicle import VehicleState
from sim.wind import WindSpec

# The file defaults of fields whose dataclass has none (or another: the cap, the helix)
INNER_RATE_HZ = 1000.0  # [time] inner_rate_hz
OUTER_RATE_HZ = 100.0  # [time] outer_rate_hz
TOLERANCE_M = 0.01  # [metrics] tolerance_m: the settling tolerance of Tables 5-6's positions
TOLERANCE_RAD = 0.01  # [metrics] tolerance_rad: and of their angles
PREDICT_NEIGHBOURS = True  # [observer] predict_neighbours
YAW_D_RAD = 0.0  # [attitude_control] yaw_rad: psi_d
LEADER_KIND = "virtual"  # [leader] kind
HELIX = "helix"  # [leader.trajectory] kind: the one trajectory there is
DEGREE_CAP = 3.0  # [position_control] degree_cap: Section IV's largest sum_j a_ij (agents/position.py);
# "off": the law as printed
ZENOH_KEY_FORBIDDEN = "/*?$# "  # what a swarm_id (one chunk of a Zenoh key) must not hold
_STILL = Disturbance()  # [disturbance]: still air, seed 0
_SCENARIO_DEFAULTS = {f.name: f.default for f in dataclasses.fields(Scenario) if f.default is not dataclasses.MISSING}
_AT_REST = [0.0, 0.0, 0.0]  # a follower's initial velocity, attitude and attitude rate unless given


def _disturbance(t: Table) -> tuple[Disturbance, dict]:
    """[disturbance]: the seed and the wind; and its sensor table's values."""
    seed = t.raw("seed", _STILL.seed)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"{t.name_of('seed')} must be a non-negative integer, got {seed!r}")
    mean = t.vector("wind_mps", 3, list(_STILL.wind.mean_enu_mps))
    turbulence = t.string("turbulence", _STILL.wind.turbulence, choices=set(TURBULENCE_LEVELS))
    altitude = t.number("turbulence_altitude_m", _STILL.wind.altitude_m)
    lo, hi = ALTITUDE_RANGE_M
    if not lo <= altitude <= hi:
        raise ScenarioError(f"{t.name_of('turbulence_altitude_m')} must be in [{lo:.2f}, {hi:.1f}] m (the Dryden "
                            f"low-altitude model), got {altitude}")
    airspeed = t.number("turbulence_airspeed_mps", positive=True) if t.has("turbulence_airspeed_mps") else None
    sensor = sensor_values(t.table("sensor", {}))
    t.done()
    return Disturbance(WindSpec(tuple(mean.tolist()), turbulence, altitude, airspeed), seed), sensor


def _estimate(t: Table, key: str, leader_value: np.ndarray) -> np.ndarray:
    """An observer's initial estimate: a vector, or "leader" for the leader's initial value (Table 4)."""
    v = t.raw(key, "leader")
    return leader_value.copy() if v == "leader" else t.vector(key)


def parse_scenario(data: dict, base_dir: Path | None = None) -> Scenario:
    """Validate a parsed TOML document and build the Scenario. base_dir: where the document's
    relative paths start (a [controller] FILE.py:CLASS; default the current directory)."""
    root = Table(data, "")
    name = root.string("name")
    description = root.string("description", "")
    duration_s = root.number("duration_s", positive=True)
    swarm_id = root.string("swarm_id", name)
    ground_z_m = root.number("ground_z_m") if root.has("ground_z_m") else None
    if not swarm_id or any(c in swarm_id for c in ZENOH_KEY_FORBIDDEN):
        raise ScenarioError(f"swarm_id must be a non-empty Zenoh key chunk (no / * ? $ # or spaces), got {swarm_id!r}")

    time_t = root.table("time")
    inner_hz = time_t.number("inner_rate_hz", INNER_RATE_HZ, positive=True)
    outer_hz = time_t.number("outer_rate_hz", OUTER_RATE_HZ, positive=True)
    time_t.done()
    check_rates(inner_hz, outer_hz)

    o = root.table("origin", {})
    home = GeodeticOrigin()
    origin = GeodeticOrigin(o.number("lat_deg", home.lat_deg), o.number("lon_deg", home.lon_deg),
                            o.number("alt_m", home.alt_m))
    if not -90 <= origin.lat_deg <= 90:
        raise ScenarioError(f"origin.lat_deg must be in [-90, 90], got {origin.lat_deg}")
    o.done()

    vt = root.table("vehicle", {})
    base = dataclasses.asdict(vehicle_params(vt, {}))
    vt.done()
    shared_plant = plant_values(root.table("plant", {}))
    disturbance, shared_sensor = _disturbance(root.table("disturbance", {}))

    lt = root.table("leader")
    leader_kind = lt.string("kind", LEADER_KIND, choices=set(LEADER_KINDS))
    trajectory = _leader_path(lt, root.has("mission"))
    leader_model = vehicle_params(lt.table("vehicle", {}), base)
    leader_truth, leader_plant = plant_truth(leader_model, plant_values(lt.table("plant", {})), shared_plant,
                                              "leader.plant")
    leader_sensor = sensor_noise(sensor_values(lt.table("sensor", {})), shared_sensor)
    lt.done()
    p0, v0, _ = trajectory.state(0.0)
    mission = parse_mission(root.table("mission"), base_dir, origin, tuple(p0.tolist())) if root.has("mission") else ()
    leader = VehicleSpec(0, leader_truth, VehicleState(p0, v0), model=leader_model, plant=leader_plant,
                         sensor=leader_sensor)

    ftabs = root.raw("followers")
    if not isinstance(ftabs, list) or not ftabs:
        raise ScenarioError("followers must be a non-empty array of tables ([[followers]])")
    followers = []
    for idx, raw in enumerate(ftabs):
        ft = Table(raw, f"followers[{idx}]")
        label = ft.raw("label")
        if isinstance(label, bool) or not isinstance(label, int) or label != idx + 1:
            raise ScenarioError(f"followers[{idx}].label must be {idx + 1} (followers are labelled 1..N in order), got {label!r}")
        model = vehicle_params(ft.table("vehicle", {}), base)
        truth, plant = plant_truth(model, plant_values(ft.table("plant", {})), shared_plant, f"followers[{idx}].plant")
        sensor = sensor_noise(sensor_values(ft.table("sensor", {})), shared_sensor)
        initial = VehicleState(ft.vector("position_m"), ft.vector("velocity_mps", 3, _AT_REST),
                               ft.vector("attitude_rad", 3, _AT_REST), ft.vector("attitude_rate_radps", 3, _AT_REST))

        followers.append(FollowerSpec(label, truth, initial, ft.vector("offset_m"),
                                      _estimate(ft, "observer_position_m", p0), _estimate(ft, "observer_velocity_mps", v0),
                                      model=model, plant=plant, sensor=sensor))
        ft.done()

    gt = root.table("graph")
    edges = gt.raw("edges")
    gt.done()
    if not isinstance(edges, list):
        raise ScenarioError(f"graph.edges must be a list of [from, to] pairs, got {edges!r}")
    for e in edges:
        if not isinstance(e, list) or len(e) != 2 or not all(isinstance(c, int) and not isinstance(c, bool) for c in e):
            raise ScenarioError(f"graph.edges: {e!r} is not a [from, to] pair of labels")
    try:
        graph = Graph.from_edges(len(followers), edges)
    except GraphError as exc:
        raise ScenarioError(f"graph.edges: {exc}") from None

    def _build(path: str, fn):
        try:
            return fn()
        except ValueError as exc:
            raise ScenarioError(f"{path}: {exc}") from None

    ot = root.table("observer", {})
    og, ox = ObserverGains(), ObserverExchange()
    observer = _build("observer", lambda: ObserverGains(tuple(ot.vector("eta", 3, list(og.eta))),
                                                        tuple(ot.vector("alpha", 3, list(og.alpha)))))
    predict = ot.boolean("predict_neighbours", PREDICT_NEIGHBOURS)
    kind = ot.string("exchange", ox.kind, choices=set(EXCHANGES))
    steps = ot.number("pipeline_steps", ox.steps, positive=True)
    if not steps.is_integer():
        raise ScenarioError(f"observer.pipeline_steps must be a whole number, got {steps}")
    exchange = _build("observer", lambda: ObserverExchange(kind, int(steps), graph.jacobi_radius()))
    ot.done()
    pt = root.table("position_control", {})
    cap = math.inf if pt.raw("degree_cap", None) == "off" else pt.number("degree_cap", DEGREE_CAP)
    pg = PositionGains()
    position = _build("position_control", lambda: PositionGains(pt.number("k1", pg.k1), pt.number("k2", pg.k2),
                                                                 pt.number("alpha1", pg.alpha1), cap))
    pt.done()
    at = root.table("attitude_control", {})
    ag = AttitudeGains()
    attitude = _build("attitude_control", lambda: AttitudeGains(at.number("k3", ag.k3), at.number("k4", ag.k4),
                                                                 at.number("alpha3", ag.alpha3)))
    yaw_d = at.number("yaw_rad", YAW_D_RAD)
    at.done()
    dt_ = root.table("differentiator", {})
    dp = DifferentiatorParams()
    diff = _build("differentiator", lambda: DifferentiatorParams(dt_.number("bandwidth_radps", dp.bandwidth_radps),
                                                                  dt_.number("exponent", dp.exponent)))
    dt_.done()

    act = root.table("actuators", {})
    profiles = {"ideal": IDEAL}
    rt = act.table("realistic", {})
    profiles["realistic"] = _build("actuators.realistic", lambda: ActuatorProfile(
        "realistic", rt.number("thrust_to_weight_max", REALISTIC.thrust_to_weight_max, positive=True),
        math.radians(rt.number("tilt_max_deg", math.degrees(REALISTIC.tilt_max_rad), positive=True)),
        rt.number("vertical_thrust_min_ratio", REALISTIC.vertical_thrust_min_ratio)))
    rt.done()
    profile_name = act.string("profile", IDEAL.name, choices=set(profiles))
    act.done()

    mt = root.table("metrics", {})
    tol_m = mt.number("tolerance_m", TOLERANCE_M, positive=True)
    tol_rad = mt.number("tolerance_rad", TOLERANCE_RAD, positive=True)
    mt.done()
    network = _network(root.table("network", {}), len(followers))
    link_network = _channel(root.table("link_network", {}))
    agt = root.table("agent", {})
    timeout_s = agt.number("neighbour_timeout_s", _SCENARIO_DEFAULTS["neighbour_timeout_s"], positive=True)
    reengage = agt.boolean("reengage_offboard", _SCENARIO_DEFAULTS["reengage_offboard"])
    readmit = agt.number("readmit_margin_m", _SCENARIO_DEFAULTS["readmit_margin_m"], nonnegative=True)
    agt.done()
    faults = _faults(root.raw("faults", []))
    controllers = parse_controller_table(root.raw("controller"), base_dir, len(followers)) \
        if root.has("controller") else ControllerChoice()
    root.done()
    s = Scenario(name, description, duration_s, swarm_id, inner_hz, outer_hz, origin, leader_kind,
                 trajectory, leader, tuple(followers), graph, observer, predict, position, attitude,
                 yaw_d, diff, profiles, profile_name, tol_m, tol_rad, ground_z_m, exchange, disturbance=disturbance,
                 network=network,
                 link_network=link_network, neighbour_timeout_s=timeout_s, reengage_offboard=reengage,
                 readmit_margin_m=readmit, faults=faults, controllers=controllers, mission=mission)
    s.check_faults()
    return s


def _leader_path(lt: Table, has_mission: bool) -> Helix:
    """[leader.trajectory], the helix; with a [mission], the leader's start instead
    (``position_m``, at rest): a helix of radius 0 standing there (sim/scenario.py ``mission``)."""
    if has_mission:
        if lt.has("trajectory"):
            raise ScenarioError("leader.trajectory: a leader with a [mission] flies the mission, not a trajectory: "
                                "give leader.position_m, where it starts, instead")
        return Helix(0.0, 0.0, 0.0, 0.0, tuple(lt.vector("position_m").tolist()))
    if lt.has("position_m"):
        raise ScenarioError("leader.position_m: only a leader with a [mission] is placed by position_m; a trajectory's "
                            "leader starts on it")
    tt = lt.table("trajectory")
    tt.string("kind", HELIX, choices={HELIX})
    trajectory = Helix(tt.number("radius_m", nonnegative=True), tt.number("rate_radps"),
                       tt.number("climb_mps", 0.0), tt.number("phase_rad", 0.0),
                       tuple(tt.vector("center_m", 3, [0.0, 0.0, 0.0])))
    tt.done()
    return trajectory


def _channel(t: Table) -> ChannelSpec:
    """A channel's impairments (sim/network.py), every key optional; the table may hold others
    the caller reads first."""
    values = {}
    for key in CHANNEL_KEYS:
        if t.has(key):
            if key == "seed":
                v = t.raw(key)
                if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                    raise ScenarioError(f"{t.name_of(key)} must be an integer >= 0, got {v!r}")
                values[key] = v
            else:
                values[key] = t.number(key, nonnegative=True)
    t.done()
    try:
        return ChannelSpec(**values)
    except ValueError as exc:
        raise ScenarioError(f"{t.path}: {exc}") from None


def _network(t: Table, n_followers: int) -> NetworkModel:
    """[network]: the default channel of every estimate edge, [[network.edges]] per edge (from,
    to and the channel keys), [[network.partitions]] (t_start_s, t_end_s, labels)."""
    edges_raw = t.raw("edges", [])
    parts_raw = t.raw("partitions", [])
    default = _channel(t)
    edges = {}
    if not isinstance(edges_raw, list):
        raise ScenarioError("network.edges must be an array of tables ([[network.edges]])")
    for i, raw in enumerate(edges_raw):
        et = Table(raw, f"network.edges[{i}]")
        ends = []
        for key in ("from", "to"):
            v = et.raw(key)
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= n_followers:
                raise ScenarioError(f"network.edges[{i}].{key} must be a label in 0..{n_followers}, got {v!r}")
            ends.append(v)
        values = {k: getattr(default, k) for k in CHANNEL_KEYS}
        spec = _channel(et)
        values.update({k: getattr(spec, k) for k in CHANNEL_KEYS if k in et.data})
        edges[(ends[0], ends[1])] = ChannelSpec(**values)
    if not isinstance(parts_raw, list):
        raise ScenarioError("network.partitions must be an array of tables ([[network.partitions]])")
    partitions = []
    for i, raw in enumerate(parts_raw):
        pt = Table(raw, f"network.partitions[{i}]")
        labels = pt.raw("labels")
        if not isinstance(labels, list) or not all(isinstance(x, int) and not isinstance(x, bool) for x in labels):
            raise ScenarioError(f"network.partitions[{i}].labels must be a list of follower labels, got {labels!r}")
        try:
            partitions.append(Partition(pt.number("t_start_s"), pt.number("t_end_s"), frozenset(labels)))
        except ValueError as exc:
            raise ScenarioError(f"network.partitions[{i}]: {exc}") from None
        pt.done()
    return NetworkModel(default, edges, tuple(partitions))


def _faults(raw) -> tuple[Fault, ...]:
    """[[faults]]: t_s, verb (kill | stop | restart), target (agent | autopilot), label, for_s (stop)."""
    if not isinstance(raw, list):
        raise ScenarioError("faults must be an array of tables ([[faults]])")
    out = []
    for i, item in enumerate(raw):
        ft = Table(item, f"faults[{i}]")
        label = ft.raw("label")
        if isinstance(label, bool) or not isinstance(label, int):
            raise ScenarioError(f"faults[{i}].label must be a vehicle label, got {label!r}")
        try:
            out.append(Fault(ft.number("t_s", nonnegative=True), ft.string("verb", choices=set(VERBS)),
                             ft.string("target", choices=set(TARGETS)), label, ft.number("for_s", 0.0)))
        except FaultError as exc:
            raise ScenarioError(f"faults[{i}]: {exc}") from None
        ft.done()
    return tuple(out)


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name (e.g. "paper") or a TOML file by path."""
    text: str
    source = str(name_or_path)
    path = Path(source)
    if path.suffix == SUFFIX or path.exists():
        try:
            text = path.read_text()
        except OSError as exc:
            raise ScenarioError(f"cannot read scenario file {source}: {exc.strerror}") from None
    else:
        builtin = builtin_text(source)
        if builtin is None:
            raise ScenarioError(f"no scenario {source!r}: not a file, and not a built-in ({', '.join(builtin_names())})")
        text = builtin
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    try:
        return parse_scenario(data, path.resolve().parent if path.exists() else None)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None
