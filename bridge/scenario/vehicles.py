"""A vehicle's tables: ``[vehicle]`` (the controller's model, VehicleParams), ``[plant]`` (where
the truth differs from it, as a ratio or an absolute value, and PlantSpec's extras) and
``[disturbance.sensor]`` (SensorNoise): their keys, for the reader and the writer, and their
parsing."""
from __future__ import annotations

import dataclasses

from bridge.scenario.table import Table
from sim.scenario import ScenarioError
from sim.sensors import SensorNoise
from sim.vehicle import PlantSpec, VehicleParams

MS_PER_S = 1e3  # [plant] thrust_lag_ms is in ms, PlantSpec.thrust_lag_s in s
S_PER_MS = 1e-3

VEHICLE_FIELDS = [f.name for f in dataclasses.fields(VehicleParams)]
# Fields that may be 0 (every other must be positive)
MAY_BE_ZERO = {"drag_x_kgps", "drag_y_kgps", "drag_z_kgps", "damping_theta_kgmps", "damping_psi_kgm2ps",
               "damping_phi_kgmps"}


def vehicle_params(t: Table, base: dict) -> VehicleParams:
    """A [vehicle] table's values over ``base`` (the shared [vehicle]'s, as a dict)."""
    values = dict(base)
    for key in VEHICLE_FIELDS:
        if t.has(key):
            values[key] = t.number(key, nonnegative=True, positive=key not in MAY_BE_ZERO)
    t.done()
    try:
        return VehicleParams(**values)
    except ValueError as exc:
        raise ScenarioError(f"{t.path}: {exc}") from None


# [plant]: a truth field of VehicleParams as an absolute value, or as a ratio to the model's.
RATIO_OF = {"mass_kg": "mass_ratio",
            "inertia_theta_kgm2": "inertia_ratio", "inertia_psi_kgm2": "inertia_ratio",
            "inertia_phi_kgm2": "inertia_ratio",
            "drag_x_kgps": "drag_ratio", "drag_y_kgps": "drag_ratio", "drag_z_kgps": "drag_ratio"}
_NO_PLANT = PlantSpec()
PLANT_DEFAULTS = {"thrust_constant_ratio": _NO_PLANT.thrust_constant_ratio,
                  "thrust_lag_ms": _NO_PLANT.thrust_lag_s * MS_PER_S, "drag_quadratic_kgpm": _NO_PLANT.drag_quadratic_kgpm}
# [disturbance.sensor] keys -> SensorNoise fields
SENSOR_KEYS = {"pos_noise_m": "pos_m", "vel_noise_mps": "vel_mps", "att_noise_rad": "att_rad",
               "pos_bias_m_per_sqrt_s": "pos_bias_m_per_sqrt_s", "vel_bias_mps_per_sqrt_s": "vel_bias_mps_per_sqrt_s",
               "att_bias_rad_per_sqrt_s": "att_bias_rad_per_sqrt_s"}


def plant_values(t: Table) -> dict:
    """A [plant] table's values, checked (absolute fields, ratios, the rotor lag, quadratic drag)."""
    out = {}
    for key in VEHICLE_FIELDS:
        if t.has(key):
            out[key] = t.number(key, nonnegative=True, positive=key not in MAY_BE_ZERO)
    for key in ("mass_ratio", "inertia_ratio", "thrust_constant_ratio"):
        if t.has(key):
            out[key] = t.number(key, positive=True)
    for key in ("drag_ratio", "thrust_lag_ms", "drag_quadratic_kgpm"):
        if t.has(key):
            out[key] = t.number(key, nonnegative=True)
    for field, ratio in RATIO_OF.items():
        if field in out and ratio in out:
            raise ScenarioError(f"{t.path}.{field} and {t.path}.{ratio} both set: give the truth as a ratio or "
                                f"as an absolute value, not both")
    t.done()
    return out


def plant_truth(model: VehicleParams, own: dict, shared: dict, path: str) -> tuple[VehicleParams, PlantSpec]:
    """The plant's truth from the controller's model and the [plant] values: the vehicle's own
    first, then the shared ones; an absolute value before a ratio of the same level."""
    values = dataclasses.asdict(model)
    for field in VEHICLE_FIELDS:
        for level in (own, shared):
            if field in level:
                values[field] = level[field]
                break
            ratio = RATIO_OF.get(field)
            if ratio in level:
                values[field] = values[field] * level[ratio]
                break
    extra = {k: own.get(k, shared.get(k, default)) for k, default in PLANT_DEFAULTS.items()}
    try:
        truth = VehicleParams(**values)
        plant = PlantSpec(extra["thrust_constant_ratio"], extra["thrust_lag_ms"] * S_PER_MS, extra["drag_quadratic_kgpm"])
    except ValueError as exc:
        raise ScenarioError(f"{path}: {exc}") from None
    return truth, plant


def sensor_values(t: Table) -> dict:
    """A [disturbance.sensor] (or a vehicle's ``sensor``) table's values, checked."""
    out = {key: t.number(key, nonnegative=True) for key in SENSOR_KEYS if t.has(key)}
    t.done()
    return out


def sensor_noise(own: dict, shared: dict) -> SensorNoise:
    """A vehicle's sensor noise: its own values over the shared ones."""
    merged = {**shared, **own}
    return SensorNoise(**{SENSOR_KEYS[k]: v for k, v in merged.items()})
