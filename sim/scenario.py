"""The scenario model: the dataclasses a run is made of (no files: bridge/scenario/reader.py
reads TOML into these).

A ``Scenario`` is everything a run needs: timing, the leader's trajectory and vehicle, the
followers (initial states, offsets d_i0, observer initial estimates), the graph, every law's
gains, the actuator profiles and the settling tolerances, and the disturbances. ``ScenarioError``
names the field at fault; ``with_overrides`` applies command-line options and checks them.

Each vehicle has two descriptions: ``model``, the controller's belief (the scenario's
``[vehicle]`` values: what the laws and the autopilot are configured with), and ``params`` /
``plant``, the truth the plant integrates (``[plant]``: mass, inertia and thrust-constant
mismatch, rotor lag, quadratic drag). ``sensor`` is the noise on what its autopilot reports;
the wind and the seed of every random draw are the scenario's ``disturbance``.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from agents.attitude import AttitudeGains
from agents.differentiator import DifferentiatorParams
from agents.graph import Graph
from agents.leader import Helix
from agents.nominal import NominalVehicle
from agents.observer import ObserverExchange, ObserverGains
from agents.position import PositionGains
from agents.thrust_attitude import ActuatorProfile
from sim.faults import Fault, FaultError, check_schedule
from sim.mission import MissionItem, mission_refusal
from sim.network import ChannelSpec, NetworkModel
from sim.random_streams import check_seed
from sim.sensors import SensorNoise
from sim.vehicle import PlantSpec, VehicleParams, VehicleState
from sim.wind import WindSpec


class ScenarioError(ValueError):
    """A scenario file is wrong; the message names the field."""


LEADER_KINDS = ("virtual", "vehicle")  # the trajectory alone, or flown on a vehicle


@dataclass(frozen=True)
class GeodeticOrigin:
    """Where ENU (0, 0, 0) is on the WGS-84 ellipsoid; by default PX4 SITL's home (Zurich)."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0


@dataclass(frozen=True)
class VehicleSpec:
    label: int
    params: VehicleParams  # the plant's truth
    initial: VehicleState
    model: VehicleParams | None = field(default=None, kw_only=True)  # the controller's belief (None: the truth)
    plant: PlantSpec = field(default_factory=PlantSpec, kw_only=True)  # the truth beyond (4)-(5)
    sensor: SensorNoise = field(default_factory=SensorNoise, kw_only=True)  # errors of what the autopilot reports

    @property
    def nominal_params(self) -> VehicleParams:
        """The controller's belief about this vehicle, as parameters."""
        return self.model if self.model is not None else self.params

    @property
    def nominal(self) -> NominalVehicle:
        """The laws' model of this vehicle: its ``[vehicle]`` values, whatever the plant is."""
        return self.nominal_params.nominal()

    @property
    def mass_ratio(self) -> float:
        """The plant's mass over the controller's."""
        return self.params.mass_kg / self.nominal_params.mass_kg


@dataclass(frozen=True)
class Disturbance:
    """What acts on every vehicle from outside: the wind, and the seed every random draw
    (turbulence, sensor noise) derives from, with each vehicle's label."""

    wind: WindSpec = WindSpec()
    seed: int = 0

    def __post_init__(self) -> None:
        try:
            object.__setattr__(self, "seed", check_seed(self.seed))
        except ValueError as exc:
            raise ScenarioError(f"disturbance.seed: {exc}") from None


@dataclass(frozen=True)
class FollowerSpec(VehicleSpec):
    offset_m: np.ndarray = field(default_factory=lambda: np.zeros(3))  # d_i0
    observer_p0_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    observer_v0_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True)
class ControllerEntry:
    """A controller class for followers (agents/controller.py): ``ref`` is how it was named
    (MODULE:CLASS, or FILE.py:CLASS with an absolute path), ``cls`` the class itself (resolved by
    bridge/scenario/controller_loader.py: this floor imports nothing), ``params`` its [controller] params."""

    ref: str
    cls: type = field(compare=False)
    params: dict = field(default_factory=dict)


@dataclass(frozen=True)
class ControllerChoice:
    """Which controller each follower runs: ``per_vehicle`` by label, else ``default``, else (None)
    the paper's follower (sim/controllers.py)."""

    default: ControllerEntry | None = None
    per_vehicle: dict = field(default_factory=dict)  # label -> ControllerEntry

    def for_label(self, label: int) -> ControllerEntry | None:
        return self.per_vehicle.get(label, self.default)

    @property
    def paper(self) -> bool:
        """Every follower runs the paper's controller."""
        return self.default is None and not self.per_vehicle


@dataclass(frozen=True)
class Scenario:
    name: str
    description: str
    duration_s: float
    swarm_id: str
    inner_rate_hz: float
    outer_rate_hz: float
    origin: GeodeticOrigin
    leader_kind: str  # "virtual" | "vehicle"
    trajectory: Helix
    leader: VehicleSpec  # starts on the trajectory
    followers: tuple[FollowerSpec, ...]
    graph: Graph
    observer: ObserverGains
    predict_neighbours: bool
    position: PositionGains
    attitude: AttitudeGains
    yaw_d_rad: float
    differentiator: DifferentiatorParams
    profiles: dict  # name -> ActuatorProfile
    profile_name: str
    tolerance_m: float
    tolerance_rad: float
    ground_z_m: float | None = None  # optional ground plane (ENU z): vehicles rest and land on it
    exchange: ObserverExchange = ObserverExchange()  # how followers exchange the observer's rates
    network: NetworkModel = NetworkModel()  # the emulated network between agents (sim/network.py)
    link_network: ChannelSpec = ChannelSpec()  # the emulated agent-autopilot MAVLink links
    neighbour_timeout_s: float = 0.1  # a neighbour's newest message older than this is out of the sums
    reengage_offboard: bool = True  # an agent whose vehicle left OFFBOARD while it was away selects it again
    readmit_margin_m: float = 0.2  # a dropped neighbour is taken back once its formation error is within this of ours
    faults: tuple[Fault, ...] = ()  # scheduled faults (sim/faults.py)
    disturbance: Disturbance = Disturbance()  # wind and the seed of the random draws
    controllers: ControllerChoice = ControllerChoice()  # the followers' controllers (default: the paper's)
    # The leader's mission (sim/mission.py, ENU): with one, the leader on its vehicle flies it
    # (AUTO.MISSION, armed at t = 0 where it starts, at rest); ``trajectory`` is then that start,
    # standing still (a helix of radius 0), and a virtual leader is refused (``check_mission``).
    mission: tuple[MissionItem, ...] = ()

    @property
    def profile(self) -> ActuatorProfile:
        return self.profiles[self.profile_name]

    @property
    def vehicles(self) -> tuple[VehicleSpec, ...]:
        """The leader's spec, then the followers'."""
        return (self.leader,) + tuple(self.followers)

    @property
    def labels(self) -> tuple[int, ...]:
        return (0,) + tuple(f.label for f in self.followers)

    @property
    def inner_steps_per_outer(self) -> int:
        return int(round(self.inner_rate_hz / self.outer_rate_hz))

    def vehicle(self, label: int) -> VehicleSpec:
        if label == 0:
            return self.leader
        for f in self.followers:
            if f.label == label:
                return f
        raise ScenarioError(f"scenario {self.name} has no vehicle {label} (labels {list(self.labels)})")

    def offsets(self) -> dict[int, np.ndarray]:
        out = {0: np.zeros(3)}
        out.update({f.label: f.offset_m for f in self.followers})
        return out

    def mavlink_thrust_full_scale_n(self, label: int) -> float:
        """The thrust in N that normalized thrust 1.0 means on the wire.

        T_max of the active profile; the ideal profile has none, so the realistic profile's
        (every scenario has one, with a finite T_max: 2.5 m g by default), for the controller's
        mass: agent and autopilot are configured alike, whatever the plant's truth is."""
        params = self.vehicle(label).nominal_params
        prof = self.profile if math.isfinite(self.profile.thrust_to_weight_max) else self.profiles["realistic"]
        return prof.thrust_max_n(params.mass_kg, params.gravity_mps2)

    def with_overrides(self, *, profile: str | None = None, duration_s: float | None = None,
                       outer_rate_hz: float | None = None, inner_rate_hz: float | None = None,
                       predict_neighbours: bool | None = None, leader_kind: str | None = None,
                       exchange: str | None = None, wind_mps: float | None = None,
                       wind_from_deg: float | None = None, turbulence: str | None = None,
                       mass_ratio: float | None = None, thrust_lag_ms: float | None = None,
                       pos_noise_m: float | None = None, vel_noise_mps: float | None = None,
                       att_noise_rad: float | None = None, drag_quadratic_kgpm: float | None = None,
                       seed: int | None = None, net: dict | None = None, link_net: dict | None = None,
                       partitions=(), faults=(), controller: ControllerEntry | None = None) -> "Scenario":
        """A copy with command-line options applied (None: keep the scenario's). The
        disturbance options (the issue's --wind, --turbulence, --mass-ratio, --thrust-lag-ms,
        --pos-noise-m, --seed and their kin) apply to every vehicle: ``override_disturbances``.
        net and link_net are channel values (sim/network.py CHANNEL_KEYS) for every estimate
        edge and every MAVLink link; partitions and faults are added to the scenario's own;
        controller (``--controller``) replaces the scenario's choice for every follower."""
        base = self.override_disturbances(wind_mps=wind_mps, wind_from_deg=wind_from_deg, turbulence=turbulence,
                                          mass_ratio=mass_ratio, thrust_lag_ms=thrust_lag_ms, pos_noise_m=pos_noise_m,
                                          vel_noise_mps=vel_noise_mps, att_noise_rad=att_noise_rad,
                                          drag_quadratic_kgpm=drag_quadratic_kgpm, seed=seed)
        changes: dict = {}
        try:
            if net:
                changes["network"] = NetworkModel(self.network.default.with_values(**net),
                                                  {e: c.with_values(**net) for e, c in self.network.edges.items()},
                                                  self.network.partitions)
            if link_net:
                changes["link_network"] = self.link_network.with_values(**link_net)
        except ValueError as exc:
            raise ScenarioError(f"network: {exc}") from None
        if partitions:
            network = changes.get("network", self.network)
            changes["network"] = dataclasses.replace(network, partitions=network.partitions + tuple(partitions))
        if faults:
            changes["faults"] = self.faults + tuple(faults)
        if exchange is not None:
            try:
                changes["exchange"] = dataclasses.replace(base.exchange, kind=exchange)
            except ValueError as exc:
                raise ScenarioError(f"observer.exchange: {exc}") from None
        if profile is not None:
            if profile not in base.profiles:
                raise ScenarioError(f"unknown profile {profile!r}; known: {sorted(base.profiles)}")
            changes["profile_name"] = profile
        if duration_s is not None:
            if not duration_s > 0:
                raise ScenarioError(f"duration_s must be positive, got {duration_s}")
            changes["duration_s"] = float(duration_s)
        if outer_rate_hz is not None:
            changes["outer_rate_hz"] = float(outer_rate_hz)
        if inner_rate_hz is not None:
            changes["inner_rate_hz"] = float(inner_rate_hz)
        if leader_kind is not None:
            if leader_kind not in LEADER_KINDS:
                raise ScenarioError(f"leader must be virtual or vehicle, got {leader_kind!r}")
            changes["leader_kind"] = leader_kind
        if predict_neighbours is not None:
            changes["predict_neighbours"] = bool(predict_neighbours)
        if controller is not None:
            changes["controllers"] = ControllerChoice(default=controller)
        out = dataclasses.replace(base, **changes)
        check_rates(out.inner_rate_hz, out.outer_rate_hz)
        out.check_faults()
        out.check_mission()
        return out

    def check_mission(self) -> None:
        """A mission is flown by the leader's vehicle: refused with a virtual leader, and any
        item the autopilot core could not fly (``MissionItem.refusal``)."""
        if not self.mission:
            return
        if self.leader_kind != "vehicle":
            raise ScenarioError("mission: the leader's mission is flown by its vehicle, and this leader is virtual: "
                                "run with --leader vehicle (or set [leader] kind = \"vehicle\")")
        why = mission_refusal(self.mission)
        if why is not None:
            raise ScenarioError(f"mission: {why}")

    def check_faults(self) -> None:
        """The fault schedule, the partitions and the neighbour bound fit the scenario."""
        if self.neighbour_timeout_s < 2.0 / self.outer_rate_hz - 1e-12:
            raise ScenarioError(f"agent.neighbour_timeout_s ({self.neighbour_timeout_s:g} s) must be at least two "
                                f"outer steps ({2.0 / self.outer_rate_hz:g} s): a message is one step old when used")
        vehicles = [l for l in self.labels if not (l == 0 and self.leader_kind == "virtual")]
        try:
            check_schedule(self.faults, self.labels, vehicles)
        except FaultError as exc:
            raise ScenarioError(f"faults: {exc}") from None
        for p in self.network.partitions:
            if not p.labels <= set(self.labels):
                raise ScenarioError(f"network partition {p.t_start_s:g}:{p.t_end_s:g}: no follower(s) "
                                    f"{sorted(p.labels - set(self.labels))}")
    def override_disturbances(self, *, wind_mps: float | None = None, wind_from_deg: float | None = None,
                              turbulence: str | None = None, mass_ratio: float | None = None,
                              thrust_lag_ms: float | None = None, pos_noise_m: float | None = None,
                              vel_noise_mps: float | None = None, att_noise_rad: float | None = None,
                              drag_quadratic_kgpm: float | None = None, seed: int | None = None) -> "Scenario":
        """wind_mps: the mean wind's horizontal speed (its direction kept, or from wind_from_deg,
        or from the west); turbulence: none / light / moderate / severe; mass_ratio: every plant's
        mass over its controller's; thrust_lag_ms: every rotor lag's time constant; pos_noise_m,
        vel_noise_mps, att_noise_rad: every autopilot's white noise; drag_quadratic_kgpm: every
        plant's quadratic drag; seed: of every random draw. Returns self if all are None."""
        given = {k: v for k, v in locals().items() if k != "self" and v is not None}
        if not given:
            return self
        for key, value in given.items():
            if key in ("turbulence", "seed"):
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ScenarioError(f"{key} must be a finite number, got {value!r}")
        wind = self.disturbance.wind
        try:
            if wind_mps is not None or wind_from_deg is not None:
                speed = wind.speed_mps if wind_mps is None else float(wind_mps)
                if speed < 0.0:
                    raise ValueError(f"wind speed must be >= 0, got {speed}")
                wind = wind.with_speed(speed, wind_from_deg)
            if turbulence is not None:
                wind = dataclasses.replace(wind, turbulence=turbulence)
        except ValueError as exc:
            raise ScenarioError(f"disturbance.wind: {exc}") from None
        if mass_ratio is not None and not mass_ratio > 0.0:
            raise ScenarioError(f"mass_ratio must be positive, got {mass_ratio}")
        disturbance = Disturbance(wind, self.disturbance.seed if seed is None else seed)

        def vehicle(spec: VehicleSpec) -> VehicleSpec:
            params, plant, sensor = spec.params, spec.plant, spec.sensor
            try:
                if mass_ratio is not None:
                    params = dataclasses.replace(params, mass_kg=spec.nominal_params.mass_kg * float(mass_ratio))
                if thrust_lag_ms is not None:
                    plant = dataclasses.replace(plant, thrust_lag_s=float(thrust_lag_ms) * 1e-3)
                if drag_quadratic_kgpm is not None:
                    plant = dataclasses.replace(plant, drag_quadratic_kgpm=float(drag_quadratic_kgpm))
                noise = {k: float(v) for k, v in (("pos_m", pos_noise_m), ("vel_mps", vel_noise_mps),
                                                  ("att_rad", att_noise_rad)) if v is not None}
                sensor = dataclasses.replace(sensor, **noise)
            except ValueError as exc:
                raise ScenarioError(f"vehicle {spec.label}: {exc}") from None
            return dataclasses.replace(spec, params=params, model=spec.nominal_params, plant=plant, sensor=sensor)

        return dataclasses.replace(self, disturbance=disturbance, leader=vehicle(self.leader),
                                   followers=tuple(vehicle(f) for f in self.followers))

    def disturbance_summary(self) -> dict:
        """What differs from the controller's model, per vehicle and overall (plain values, for
        reports): the wind, the seed, each vehicle's mass ratio, rotor lag, thrust-constant
        ratio, quadratic drag and sensor noise."""
        w = self.disturbance.wind
        vehicles = {}
        for spec in self.vehicles:
            if spec.label == 0 and self.leader_kind == "virtual":
                continue
            vehicles[str(spec.label)] = {
                "mass_ratio": spec.mass_ratio,
                "truth_differs_from_model": spec.params != spec.nominal_params,
                "thrust_constant_ratio": spec.plant.thrust_constant_ratio,
                "thrust_lag_s": spec.plant.thrust_lag_s,
                "drag_quadratic_kgpm": spec.plant.drag_quadratic_kgpm,
                "sensor": dataclasses.asdict(spec.sensor),
            }
        return {"seed": self.disturbance.seed, "wind_mean_enu_mps": list(w.mean_enu_mps), "wind_speed_mps": w.speed_mps,
                "turbulence": w.turbulence, "turbulence_altitude_m": w.altitude_m, "vehicles": vehicles}

    def position_noise_level_m(self) -> float:
        """The largest follower's position noise (white and random-walk bias, per axis) at the end
        of the run: the floor under any formation error it can measure."""
        return max((f.sensor.position_level_m(self.duration_s) for f in self.followers), default=0.0)


def check_rates(inner_hz: float, outer_hz: float) -> None:
    if not (inner_hz > 0 and outer_hz > 0):
        raise ScenarioError(f"time.inner_rate_hz and time.outer_rate_hz must be positive, got {inner_hz}, {outer_hz}")
    ratio = inner_hz / outer_hz
    if ratio < 1 - 1e-9 or abs(ratio - round(ratio)) > 1e-9:
        raise ScenarioError(f"time.inner_rate_hz ({inner_hz}) must be a whole multiple of time.outer_rate_hz ({outer_hz})")
