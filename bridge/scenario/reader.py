"""Scenario files (TOML): reading and validation into the scenario model (sim/scenario.py).

A scenario is a built-in name (``bridge/scenario/builtin/<name>.toml`` inside the package) or a path.
Every problem raises ``ScenarioError`` naming the field (``followers[2].position_m``):
unknown keys, wrong lengths, non-positive masses, unknown profiles, a graph that breaks
Assumptions 1-2. ``bridge/scenario/builtin/paper.toml`` documents every field.

``[vehicle]`` (and a vehicle's own ``vehicle`` table) is the controller's model; ``[plant]``
(and a vehicle's ``plant`` table, key by key over it) is where the truth differs from it, as a
ratio or an absolute value; ``[disturbance]`` is the wind and the seed, and
``[disturbance.sensor]`` (and a vehicle's ``sensor`` table) the noise on what autopilots report.
"""
from __future__ import annotations

import dataclasses
import math
import tomllib
from importlib import resources
from pathlib import Path

import numpy as np

from agents.attitude import AttitudeGains
from agents.differentiator import DifferentiatorParams
from agents.graph import Graph, GraphError
from agents.leader import Helix
from agents.observer import ObserverExchange, ObserverGains
from agents.position import PositionGains
from agents.thrust_attitude import IDEAL, ActuatorProfile
from bridge.scenario.controller_loader import controller_table, load_entry, parse_controller_table, parse_param
from bridge.cli.disturbance_args import KEYWORDS as DISTURBANCE_KEYWORDS
from sim.dryden import ALTITUDE_RANGE_M, TURBULENCE_LEVELS
from sim.faults import TARGETS, VERBS, Fault, FaultError
from sim.network import CHANNEL_KEYS, ChannelSpec, NetworkModel, Partition
from sim.scenario import ControllerChoice, Disturbance, FollowerSpec, GeodeticOrigin, Scenario, ScenarioError, VehicleSpec, check_rates
from sim.sensors import SensorNoise
from sim.vehicle import PlantSpec, VehicleParams, VehicleState
from sim.wind import WindSpec


DEGREE_CAP = 3.0  # [position_control] degree_cap unless given: Section IV's largest sum_j a_ij (agents/position.py);
# "off": the law as printed


class _Table:
    """Reads one TOML table; every key must be read once, or done() names the unknown ones."""

    def __init__(self, data, path: str) -> None:
        if not isinstance(data, dict):
            raise ScenarioError(f"{path or 'scenario'} must be a table, got {type(data).__name__}")
        self.data, self.path, self.used = data, path, set()

    def _name(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default=...):
        self.used.add(key)
        if key not in self.data:
            if default is ...:
                raise ScenarioError(f"{self._name(key)} is missing")
            return default
        return self.data[key]

    def number(self, key: str, default=..., *, positive=False, nonnegative=False) -> float:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ScenarioError(f"{self._name(key)} must be a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise ScenarioError(f"{self._name(key)} must be finite, got {v}")
        if positive and v <= 0:
            raise ScenarioError(f"{self._name(key)} must be positive, got {v}")
        if nonnegative and v < 0:
            raise ScenarioError(f"{self._name(key)} must not be negative, got {v}")
        return v

    def string(self, key: str, default=..., choices=None) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str):
            raise ScenarioError(f"{self._name(key)} must be a string, got {v!r}")
        if choices is not None and v not in choices:
            raise ScenarioError(f"{self._name(key)} must be one of {sorted(choices)}, got {v!r}")
        return v

    def boolean(self, key: str, default=...) -> bool:
        v = self.raw(key, default)
        if not isinstance(v, bool):
            raise ScenarioError(f"{self._name(key)} must be true or false, got {v!r}")
        return v

    def vector(self, key: str, n: int = 3, default=...) -> np.ndarray:
        v = self.raw(key, default)
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise ScenarioError(f"{self._name(key)} must be a list of {n} numbers, got {v!r}")
        if any(isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c) for c in v):
            raise ScenarioError(f"{self._name(key)} must hold {n} finite numbers, got {v!r}")
        return np.array(v, dtype=float)

    def table(self, key: str, default=...) -> "_Table":
        return _Table(self.raw(key, default if default is ... else {}), self._name(key))

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise ScenarioError(f"unknown key(s) {', '.join(self._name(k) for k in unknown)}")


_VEHICLE_FIELDS = [f.name for f in dataclasses.fields(VehicleParams)]


_MAY_BE_ZERO = {"drag_x_kgps", "drag_y_kgps", "drag_z_kgps", "damping_theta_kgmps", "damping_psi_kgm2ps",
                "damping_phi_kgmps"}


def _vehicle_params(t: _Table, base: dict) -> VehicleParams:
    values = dict(base)
    for key in _VEHICLE_FIELDS:
        if t.has(key):
            values[key] = t.number(key, nonnegative=True, positive=key not in _MAY_BE_ZERO)
    t.done()
    try:
        return VehicleParams(**values)
    except ValueError as exc:
        raise ScenarioError(f"{t.path}: {exc}") from None


# [plant]: a truth field of VehicleParams as an absolute value, or as a ratio to the model's.
_RATIO_OF = {"mass_kg": "mass_ratio",
             "inertia_theta_kgm2": "inertia_ratio", "inertia_psi_kgm2": "inertia_ratio",
             "inertia_phi_kgm2": "inertia_ratio",
             "drag_x_kgps": "drag_ratio", "drag_y_kgps": "drag_ratio", "drag_z_kgps": "drag_ratio"}
_PLANT_DEFAULTS = {"thrust_constant_ratio": 1.0, "thrust_lag_ms": 0.0, "drag_quadratic_kgpm": 0.0}
# [disturbance.sensor] keys -> SensorNoise fields
_SENSOR_KEYS = {"pos_noise_m": "pos_m", "vel_noise_mps": "vel_mps", "att_noise_rad": "att_rad",
                "pos_bias_m_per_sqrt_s": "pos_bias_m_per_sqrt_s", "vel_bias_mps_per_sqrt_s": "vel_bias_mps_per_sqrt_s",
                "att_bias_rad_per_sqrt_s": "att_bias_rad_per_sqrt_s"}


def _plant_values(t: _Table) -> dict:
    """A [plant] table's values, checked (absolute fields, ratios, the rotor lag, quadratic drag)."""
    out = {}
    for key in _VEHICLE_FIELDS:
        if t.has(key):
            out[key] = t.number(key, nonnegative=True, positive=key not in _MAY_BE_ZERO)
    for key in ("mass_ratio", "inertia_ratio", "thrust_constant_ratio"):
        if t.has(key):
            out[key] = t.number(key, positive=True)
    for key in ("drag_ratio", "thrust_lag_ms", "drag_quadratic_kgpm"):
        if t.has(key):
            out[key] = t.number(key, nonnegative=True)
    for field, ratio in _RATIO_OF.items():
        if field in out and ratio in out:
            raise ScenarioError(f"{t.path}.{field} and {t.path}.{ratio} both set: give the truth as a ratio or "
                                f"as an absolute value, not both")
    t.done()
    return out


def _plant_truth(model: VehicleParams, own: dict, shared: dict, path: str) -> tuple[VehicleParams, PlantSpec]:
    """The plant's truth from the controller's model and the [plant] values: the vehicle's own
    first, then the shared ones; an absolute value before a ratio of the same level."""
    values = dataclasses.asdict(model)
    for field in _VEHICLE_FIELDS:
        for level in (own, shared):
            if field in level:
                values[field] = level[field]
                break
            ratio = _RATIO_OF.get(field)
            if ratio in level:
                values[field] = values[field] * level[ratio]
                break
    extra = {k: own.get(k, shared.get(k, default)) for k, default in _PLANT_DEFAULTS.items()}
    try:
        truth = VehicleParams(**values)
        plant = PlantSpec(extra["thrust_constant_ratio"], extra["thrust_lag_ms"] * 1e-3, extra["drag_quadratic_kgpm"])
    except ValueError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    return truth, plant


def _sensor_values(t: _Table) -> dict:
    out = {key: t.number(key, nonnegative=True) for key in _SENSOR_KEYS if t.has(key)}
    t.done()
    return out


def _sensor(own: dict, shared: dict) -> SensorNoise:
    merged = {**shared, **own}
    return SensorNoise(**{_SENSOR_KEYS[k]: v for k, v in merged.items()})


def _disturbance(t: _Table) -> tuple[Disturbance, dict]:
    """[disturbance]: the seed and the wind; and its sensor table's values."""
    seed = t.raw("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ScenarioError(f"{t._name('seed')} must be a non-negative integer, got {seed!r}")
    mean = t.vector("wind_mps", 3, [0.0, 0.0, 0.0])
    turbulence = t.string("turbulence", "none", choices=set(TURBULENCE_LEVELS))
    altitude = t.number("turbulence_altitude_m", 10.0)
    lo, hi = ALTITUDE_RANGE_M
    if not lo <= altitude <= hi:
        raise ScenarioError(f"{t._name('turbulence_altitude_m')} must be in [{lo:.2f}, {hi:.1f}] m (the Dryden "
                            f"low-altitude model), got {altitude}")
    airspeed = t.number("turbulence_airspeed_mps", positive=True) if t.has("turbulence_airspeed_mps") else None
    sensor = _sensor_values(t.table("sensor", {}))
    t.done()
    return Disturbance(WindSpec(tuple(mean.tolist()), turbulence, altitude, airspeed), seed), sensor


def _estimate(t: _Table, key: str, leader_value: np.ndarray) -> np.ndarray:
    """An observer's initial estimate: a vector, or "leader" for the leader's initial value (Table 4)."""
    v = t.raw(key, "leader")
    return leader_value.copy() if v == "leader" else t.vector(key)


def parse_scenario(data: dict, base_dir: Path | None = None) -> Scenario:
    """Validate a parsed TOML document and build the Scenario. base_dir: where the document's
    relative paths start (a [controller] FILE.py:CLASS; default the current directory)."""
    root = _Table(data, "")
    name = root.string("name")
    description = root.string("description", "")
    duration_s = root.number("duration_s", positive=True)
    swarm_id = root.string("swarm_id", name)
    ground_z_m = root.number("ground_z_m") if root.has("ground_z_m") else None
    if not swarm_id or any(c in swarm_id for c in "/*?$# "):
        raise ScenarioError(f"swarm_id must be a non-empty Zenoh key chunk (no / * ? $ # or spaces), got {swarm_id!r}")

    time_t = root.table("time")
    inner_hz = time_t.number("inner_rate_hz", 1000.0, positive=True)
    outer_hz = time_t.number("outer_rate_hz", 100.0, positive=True)
    time_t.done()
    check_rates(inner_hz, outer_hz)

    o = root.table("origin", {})
    origin = GeodeticOrigin(o.number("lat_deg", 47.397742), o.number("lon_deg", 8.545594), o.number("alt_m", 488.0))
    if not -90 <= origin.lat_deg <= 90:
        raise ScenarioError(f"origin.lat_deg must be in [-90, 90], got {origin.lat_deg}")
    o.done()

    vt = root.table("vehicle", {})
    base = dataclasses.asdict(_vehicle_params(vt, {}))
    vt.done()
    shared_plant = _plant_values(root.table("plant", {}))
    disturbance, shared_sensor = _disturbance(root.table("disturbance", {}))

    lt = root.table("leader")
    leader_kind = lt.string("kind", "virtual", choices={"virtual", "vehicle"})
    tt = lt.table("trajectory")
    tt.string("kind", "helix", choices={"helix"})
    trajectory = Helix(tt.number("radius_m", nonnegative=True), tt.number("rate_radps"),
                       tt.number("climb_mps", 0.0), tt.number("phase_rad", 0.0),
                       tuple(tt.vector("center_m", 3, [0.0, 0.0, 0.0])))
    tt.done()
    leader_model = _vehicle_params(lt.table("vehicle", {}), base)
    leader_truth, leader_plant = _plant_truth(leader_model, _plant_values(lt.table("plant", {})), shared_plant,
                                              "leader.plant")
    leader_sensor = _sensor(_sensor_values(lt.table("sensor", {})), shared_sensor)
    lt.done()
    p0, v0, _ = trajectory.state(0.0)
    leader = VehicleSpec(0, leader_truth, VehicleState(p0, v0), model=leader_model, plant=leader_plant,
                         sensor=leader_sensor)

    ftabs = root.raw("followers")
    if not isinstance(ftabs, list) or not ftabs:
        raise ScenarioError("followers must be a non-empty array of tables ([[followers]])")
    followers = []
    for idx, raw in enumerate(ftabs):
        ft = _Table(raw, f"followers[{idx}]")
        label = ft.raw("label")
        if isinstance(label, bool) or not isinstance(label, int) or label != idx + 1:
            raise ScenarioError(f"followers[{idx}].label must be {idx + 1} (followers are labelled 1..N in order), got {label!r}")
        model = _vehicle_params(ft.table("vehicle", {}), base)
        truth, plant = _plant_truth(model, _plant_values(ft.table("plant", {})), shared_plant, f"followers[{idx}].plant")
        sensor = _sensor(_sensor_values(ft.table("sensor", {})), shared_sensor)
        initial = VehicleState(ft.vector("position_m"), ft.vector("velocity_mps", 3, [0.0] * 3),
                               ft.vector("attitude_rad", 3, [0.0] * 3), ft.vector("attitude_rate_radps", 3, [0.0] * 3))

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
    observer = _build("observer", lambda: ObserverGains(tuple(ot.vector("eta", 3, [10.0] * 3)),
                                                        tuple(ot.vector("alpha", 3, [0.7] * 3))))
    predict = ot.boolean("predict_neighbours", True)
    kind = ot.string("exchange", "jacobi", choices={"jacobi", "pipelined"})
    steps = ot.number("pipeline_steps", 10, positive=True)
    if not steps.is_integer():
        raise ScenarioError(f"observer.pipeline_steps must be a whole number, got {steps}")
    exchange = _build("observer", lambda: ObserverExchange(kind, int(steps), graph.jacobi_radius()))
    ot.done()
    pt = root.table("position_control", {})
    cap = math.inf if pt.raw("degree_cap", None) == "off" else pt.number("degree_cap", DEGREE_CAP)
    position = _build("position_control", lambda: PositionGains(pt.number("k1", 10.0), pt.number("k2", 10.0),
                                                                 pt.number("alpha1", 0.7), cap))
    pt.done()
    at = root.table("attitude_control", {})
    attitude = _build("attitude_control", lambda: AttitudeGains(at.number("k3", 10.0), at.number("k4", 10.0),
                                                                 at.number("alpha3", 0.7)))
    yaw_d = at.number("yaw_rad", 0.0)
    at.done()
    dt_ = root.table("differentiator", {})
    diff = _build("differentiator", lambda: DifferentiatorParams(dt_.number("bandwidth_radps", 150.0),
                                                                  dt_.number("exponent", 0.9)))
    dt_.done()

    act = root.table("actuators", {})
    profiles = {"ideal": IDEAL}
    rt = act.table("realistic", {})
    profiles["realistic"] = _build("actuators.realistic", lambda: ActuatorProfile(
        "realistic", rt.number("thrust_to_weight_max", 2.5, positive=True),
        math.radians(rt.number("tilt_max_deg", 35.0, positive=True)),
        rt.number("vertical_thrust_min_ratio", 0.1)))
    rt.done()
    profile_name = act.string("profile", "ideal", choices=set(profiles))
    act.done()

    mt = root.table("metrics", {})
    tol_m = mt.number("tolerance_m", 0.01, positive=True)
    tol_rad = mt.number("tolerance_rad", 0.01, positive=True)
    mt.done()
    network = _network(root.table("network", {}), len(followers))
    link_network = _channel(root.table("link_network", {}))
    agt = root.table("agent", {})
    timeout_s = agt.number("neighbour_timeout_s", 0.1, positive=True)
    reengage = agt.boolean("reengage_offboard", True)
    readmit = agt.number("readmit_margin_m", 0.2, nonnegative=True)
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
                 readmit_margin_m=readmit, faults=faults, controllers=controllers)
    s.check_faults()
    return s


def _channel(t: _Table) -> ChannelSpec:
    """A channel's impairments (sim/network.py), every key optional; the table may hold others
    the caller reads first."""
    values = {}
    for key in CHANNEL_KEYS:
        if t.has(key):
            if key == "seed":
                v = t.raw(key)
                if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                    raise ScenarioError(f"{t._name(key)} must be an integer >= 0, got {v!r}")
                values[key] = v
            else:
                values[key] = t.number(key, nonnegative=True)
    t.done()
    try:
        return ChannelSpec(**values)
    except ValueError as exc:
        raise ScenarioError(f"{t.path}: {exc}") from None


def _network(t: _Table, n_followers: int) -> NetworkModel:
    """[network]: the default channel of every estimate edge, [[network.edges]] per edge (from,
    to and the channel keys), [[network.partitions]] (t_start_s, t_end_s, labels)."""
    edges_raw = t.raw("edges", [])
    parts_raw = t.raw("partitions", [])
    default = _channel(t)
    edges = {}
    if not isinstance(edges_raw, list):
        raise ScenarioError("network.edges must be an array of tables ([[network.edges]])")
    for i, raw in enumerate(edges_raw):
        et = _Table(raw, f"network.edges[{i}]")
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
        pt = _Table(raw, f"network.partitions[{i}]")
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
        ft = _Table(item, f"faults[{i}]")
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


# --- options on top of a scenario (command line, run.json) -------------------------------------

OPTION_KEYS = ("profile", "duration_s", "outer_rate_hz", "inner_rate_hz", "leader_kind", "exchange", "net",
               "link_net", "partition", "fault", "controller", "controller_param") + DISTURBANCE_KEYWORDS


def parse_channel_spec(text: str, what: str = "--net") -> dict:
    """'loss=0.3,burst=5,seed=1' -> {"loss": 0.3, "burst": 5.0, "seed": 1} (sim/network.py CHANNEL_KEYS)."""
    values = {}
    for item in filter(None, (x.strip() for x in str(text).split(","))):
        key, sep, value = item.partition("=")
        key = key.strip()
        if not sep or key not in CHANNEL_KEYS:
            raise ScenarioError(f"bad {what} item {item!r}: want KEY=VALUE with KEY one of {', '.join(CHANNEL_KEYS)}")
        try:
            values[key] = int(value) if key == "seed" else float(value)
        except ValueError:
            raise ScenarioError(f"bad {what} item {item!r}: {value!r} is not a number") from None
    try:
        ChannelSpec().with_values(**values)
    except ValueError as exc:
        raise ScenarioError(f"bad {what} {text!r}: {exc}") from None
    return values


def parse_partition(text: str) -> Partition:
    """'T1:T2:LABELS', e.g. '6:8:3' or '6:8:2,3'."""
    parts = str(text).split(":")
    try:
        if len(parts) != 3:
            raise ValueError("want T1:T2:LABELS")
        return Partition(float(parts[0]), float(parts[1]), frozenset(int(x) for x in parts[2].split(",") if x.strip()))
    except ValueError as exc:
        raise ScenarioError(f"bad --partition {text!r}: {exc}") from None


def apply_overrides(s: Scenario, overrides: dict) -> Scenario:
    """The scenario with the options of a command line (or of a run.json) applied; the values are
    as the command line gives them (net: a SPEC string, partition and fault: lists of strings)."""
    unknown = sorted(set(overrides) - set(OPTION_KEYS))
    if unknown:
        raise ScenarioError(f"unknown option(s) {unknown}")
    o = dict(overrides)
    net = o.pop("net", None)
    link_net = o.pop("link_net", None)
    partitions = [parse_partition(p) for p in o.pop("partition", None) or []]
    try:
        faults = [Fault.parse(f) for f in o.pop("fault", None) or []]
    except FaultError as exc:
        raise ScenarioError(str(exc)) from None
    controller, params = o.pop("controller", None), o.pop("controller_param", None) or []
    if params and not controller:
        raise ScenarioError("--controller-param goes with --controller")
    entry = load_entry(controller, dict(parse_param(p) for p in params)) if controller else None
    return s.with_overrides(controller=entry, net=parse_channel_spec(net) if net else None,
                            link_net=parse_channel_spec(link_net, "--link-net") if link_net else None,
                            partitions=partitions, faults=faults, **o)


def builtin_names() -> list[str]:
    return sorted(p.name[:-5] for p in resources.files("bridge.scenario").joinpath("builtin").iterdir() if p.name.endswith(".toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name (e.g. "paper") or a TOML file by path."""
    text: str
    source = str(name_or_path)
    path = Path(source)
    if path.suffix == ".toml" or path.exists():
        try:
            text = path.read_text()
        except OSError as exc:
            raise ScenarioError(f"cannot read scenario file {source}: {exc.strerror}") from None
    else:
        res = resources.files("bridge.scenario").joinpath("builtin", f"{source}.toml")
        if not res.is_file():
            raise ScenarioError(f"no scenario {source!r}: not a file, and not a built-in ({', '.join(builtin_names())})")
        text = res.read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    try:
        return parse_scenario(data, path.resolve().parent if path.exists() else None)
    except ScenarioError as exc:
        raise ScenarioError(f"{source}: {exc}") from None


# --- Writing: the scenario model as a TOML file that parse_scenario reads back to the same model ---

def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        f = float(v)
        if not math.isfinite(f):
            raise ScenarioError(f"cannot write the non-finite number {f} into a scenario file")
        return repr(f)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(c) for c in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def _toml_key(key) -> str:
    key = str(key)
    return key if key and all(c.isalnum() or c in "_-" for c in key) else _toml_value(key)


def _params_table(params: VehicleParams, base: VehicleParams | None = None) -> dict:
    """The fields of params (those that differ from base, if given)."""
    return {k: getattr(params, k) for k in _VEHICLE_FIELDS if base is None or getattr(params, k) != getattr(base, k)}


def _plant_table(v: VehicleSpec) -> dict:
    """[plant] values of a vehicle: its truth where it differs from its model, and PlantSpec's extras."""
    out = _params_table(v.params, v.nominal_params)
    p, default = v.plant, PlantSpec()
    if p.thrust_constant_ratio != default.thrust_constant_ratio:
        out["thrust_constant_ratio"] = p.thrust_constant_ratio
    if p.thrust_lag_s != default.thrust_lag_s:
        out["thrust_lag_ms"] = p.thrust_lag_s * 1e3
    if p.drag_quadratic_kgpm != default.drag_quadratic_kgpm:
        out["drag_quadratic_kgpm"] = p.drag_quadratic_kgpm
    return out


def _sensor_table(noise: SensorNoise) -> dict:
    return {key: getattr(noise, f) for key, f in _SENSOR_KEYS.items() if getattr(noise, f) != 0.0}


def scenario_toml(s: Scenario, header: str = "") -> str:
    """A scenario file for ``s``: ``parse_scenario(tomllib.loads(scenario_toml(s)))`` builds the
    same model (every number written with repr, which round-trips). ``header`` becomes comment
    lines at the top. The shared [vehicle] table is the first follower's model (the controller's
    belief); a vehicle whose model differs carries only its differences (``vehicle``), a plant
    that differs from its model its truth as absolute values (``plant``), and noisy sensors
    their ``sensor`` table."""
    out = [f"# {line}".rstrip() for line in header.splitlines()]

    def kv(key, value):
        out.append(f"{key} = {_toml_value(value)}")

    def table(name, items: dict):
        out.append(f"\n[{name}]")
        for k, v in items.items():
            kv(k, v)

    kv("name", s.name)
    kv("description", s.description)
    kv("duration_s", s.duration_s)
    kv("swarm_id", s.swarm_id)
    if s.ground_z_m is not None:
        kv("ground_z_m", s.ground_z_m)
    table("time", {"inner_rate_hz": s.inner_rate_hz, "outer_rate_hz": s.outer_rate_hz})
    table("origin", dataclasses.asdict(s.origin))
    shared = s.followers[0].nominal_params
    table("vehicle", _params_table(shared))
    if s.disturbance != Disturbance():
        w = s.disturbance.wind
        table("disturbance", {"seed": s.disturbance.seed, "wind_mps": list(w.mean_enu_mps),
                              "turbulence": w.turbulence, "turbulence_altitude_m": w.altitude_m,
                              **({} if w.airspeed_mps is None else {"turbulence_airspeed_mps": w.airspeed_mps})})

    def own_tables(v: VehicleSpec) -> None:
        """A vehicle's differences: its model from the shared one, its plant from its model, its sensors."""
        for key, items in (("vehicle", _params_table(v.nominal_params, shared)), ("plant", _plant_table(v)),
                           ("sensor", _sensor_table(v.sensor))):
            if items:
                out.append(f"{key} = {{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in items.items()) + " }")
    tr = s.trajectory
    out.append("\n[leader]")
    kv("kind", s.leader_kind)
    out.append(f"trajectory = {{ kind = \"helix\", radius_m = {_toml_value(tr.radius_m)}, rate_radps = "
               f"{_toml_value(tr.rate_radps)}, climb_mps = {_toml_value(tr.climb_mps)}, phase_rad = "
               f"{_toml_value(tr.phase_rad)}, center_m = {_toml_value(list(tr.center_m))} }}")
    own_tables(s.leader)
    out.append("\n[graph]                  # [from, to]: to hears from")
    pairs = [f"[{j}, {i}]" for j, i in s.graph.edges]
    rows = [", ".join(pairs[k:k + 10]) for k in range(0, len(pairs), 10)]
    out.append("edges = [\n    " + ",\n    ".join(rows) + ",\n]" if len(rows) > 1 else f"edges = [{rows[0]}]")
    table("observer", {"eta": list(s.observer.eta), "alpha": list(s.observer.alpha),
                       "predict_neighbours": s.predict_neighbours, "exchange": s.exchange.kind,
                       "pipeline_steps": s.exchange.steps})
    cap = s.position.degree_cap
    table("position_control", {"k1": s.position.k1, "k2": s.position.k2, "alpha1": s.position.alpha1,
                               "degree_cap": cap if math.isfinite(cap) else "off"})
    table("attitude_control", {"k3": s.attitude.k3, "k4": s.attitude.k4, "alpha3": s.attitude.alpha3,
                               "yaw_rad": s.yaw_d_rad})
    table("differentiator", {"bandwidth_radps": s.differentiator.bandwidth_radps,
                             "exponent": s.differentiator.exponent})
    table("actuators", {"profile": s.profile_name})
    real = s.profiles["realistic"]
    table("actuators.realistic", {"thrust_to_weight_max": real.thrust_to_weight_max,
                                  "tilt_max_deg": math.degrees(real.tilt_max_rad),
                                  "vertical_thrust_min_ratio": real.vertical_thrust_min_ratio})
    table("metrics", {"tolerance_m": s.tolerance_m, "tolerance_rad": s.tolerance_rad})
    table("agent", {"neighbour_timeout_s": s.neighbour_timeout_s, "reengage_offboard": s.reengage_offboard,
                    "readmit_margin_m": s.readmit_margin_m})

    def channel(c: ChannelSpec) -> dict:
        return {k: getattr(c, k) for k in CHANNEL_KEYS if getattr(c, k) != getattr(ChannelSpec(), k)}
    if not s.network.clean or s.network.edges:
        table("network", channel(s.network.default))
        for (j, i), c in sorted(s.network.edges.items()):
            out.append("\n[[network.edges]]")
            kv("from", j)
            kv("to", i)
            for k in CHANNEL_KEYS:  # every key: an edge's table starts from [network]'s values
                kv(k, getattr(c, k))
        for part in s.network.partitions:
            out.append("\n[[network.partitions]]")
            kv("t_start_s", part.t_start_s)
            kv("t_end_s", part.t_end_s)
            kv("labels", sorted(part.labels))
    if channel(s.link_network):
        table("link_network", channel(s.link_network))
    for fault in s.faults:
        out.append("\n[[faults]]")
        for k in ("t_s", "verb", "target", "label", "for_s"):
            kv(k, getattr(fault, k))
    if not s.controllers.paper:
        table = controller_table(s.controllers)
        out.append("\n[controller]")
        for key in ("class", "params"):
            if key in table:
                kv(key, table[key])
        for item in table.get("vehicles", []):
            out.append("\n[[controller.vehicles]]")
            for key, value in item.items():
                kv(key, value)
    for f in s.followers:
        out.append("\n[[followers]]")
        kv("label", f.label)
        kv("offset_m", f.offset_m)
        kv("position_m", f.initial.p_enu_m)
        kv("velocity_mps", f.initial.v_enu_mps)
        kv("attitude_rad", f.initial.att_rad)
        kv("attitude_rate_radps", f.initial.att_rate_radps)
        kv("observer_position_m", f.observer_p0_m)
        kv("observer_velocity_mps", f.observer_v0_mps)
        own_tables(f)
    return "\n".join(out) + "\n"
