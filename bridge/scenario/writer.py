"""Writing a scenario: the scenario model (sim/scenario.py) as a TOML file that
bridge/scenario/reader.py ``parse_scenario`` reads back to the same model (``formation scenario
new``, the benchmarks' generated swarms)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from bridge.scenario.controller_loader import controller_table
from bridge.scenario.mission_table import mission_item_table
from bridge.scenario.vehicles import MS_PER_S, SENSOR_KEYS, VEHICLE_FIELDS
from sim.network import CHANNEL_KEYS, ChannelSpec
from sim.scenario import Disturbance, Scenario, ScenarioError, VehicleSpec
from sim.sensors import SensorNoise
from sim.vehicle import PlantSpec, VehicleParams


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
    return {k: getattr(params, k) for k in VEHICLE_FIELDS if base is None or getattr(params, k) != getattr(base, k)}


def _plant_table(v: VehicleSpec) -> dict:
    """[plant] values of a vehicle: its truth where it differs from its model, and PlantSpec's extras."""
    out = _params_table(v.params, v.nominal_params)
    p, default = v.plant, PlantSpec()
    if p.thrust_constant_ratio != default.thrust_constant_ratio:
        out["thrust_constant_ratio"] = p.thrust_constant_ratio
    if p.thrust_lag_s != default.thrust_lag_s:
        out["thrust_lag_ms"] = p.thrust_lag_s * MS_PER_S
    if p.drag_quadratic_kgpm != default.drag_quadratic_kgpm:
        out["drag_quadratic_kgpm"] = p.drag_quadratic_kgpm
    return out


def _sensor_table(noise: SensorNoise) -> dict:
    return {key: getattr(noise, f) for key, f in SENSOR_KEYS.items() if getattr(noise, f) != 0.0}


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
    if s.mission:  # the leader starts where the mission's trajectory stands (sim/scenario.py)
        kv("position_m", list(tr.center_m))
    else:
        out.append(f"trajectory = {{ kind = \"helix\", radius_m = {_toml_value(tr.radius_m)}, rate_radps = "
                   f"{_toml_value(tr.rate_radps)}, climb_mps = {_toml_value(tr.climb_mps)}, phase_rad = "
                   f"{_toml_value(tr.phase_rad)}, center_m = {_toml_value(list(tr.center_m))} }}")
    own_tables(s.leader)
    if s.mission:  # a .plan's items too, resolved to ENU
        out.append("\n[mission]")
        out.append("items = [\n    " + ",\n    ".join(_toml_value(mission_item_table(i)) for i in s.mission) + ",\n]")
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
