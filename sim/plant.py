"""One vehicle's plant and measurement model, as the reference simulator and the autopilot
core both build them (so they fly the same plant, from the same seeds).

A vehicle's truth is its ``VehicleParams`` (mass, inertia, drag: mismatch runs make them differ
from the nominal the laws use) and its ``PlantSpec`` (thrust-constant ratio, rotor lag,
quadratic drag; sim/vehicle.py), in the wind of a ``WindSpec`` (sim/wind.py); what its
autopilot reports carries the errors of a ``SensorNoise`` (sim/sensors.py).
"""
from __future__ import annotations

from agents.attitude import AttitudeGains
from agents.differentiator import DifferentiatorParams
from agents.nominal import NominalVehicle
from sim.inner_loop import InnerLoop
from sim.sensors import SensorModel, SensorNoise
from sim.vehicle import PlantSpec, VehicleParams, VehicleState
from sim.wind import WindField, WindSpec


def build_inner_loop(truth: VehicleParams, model: NominalVehicle, plant: PlantSpec, wind: WindSpec | None,
                     seed: int, label: int, gains: AttitudeGains, diff: DifferentiatorParams,
                     initial: VehicleState, inner_rate_hz: float, outer_rate_hz: float):
    """One vehicle's inner loop: the plant's truth in its wind (sampled at the outer rate, from
    (seed, label)), under the attitude law designed for ``model``."""
    steps = int(round(inner_rate_hz / outer_rate_hz))
    field = WindField(wind, seed, label, 1.0 / outer_rate_hz) if wind is not None and wind.enabled else None
    return InnerLoop(truth, gains, diff, initial, 1.0 / inner_rate_hz, model, plant, field, steps)


def build_sensor(noise: SensorNoise, seed: int, label: int, outer_rate_hz: float) -> SensorModel | None:
    """One vehicle's measurement errors, a sample per outer step (None: it reports the truth)."""
    return SensorModel(noise, seed, label, 1.0 / outer_rate_hz) if noise.enabled else None


def rest_on_ground(x: list[float], ground_z_enu_m: float) -> bool:
    """Contact with a ground plane at ENU z ``ground_z_enu_m``, on the state vector ``x``
    (position, velocity ENU first, sim/vehicle.py): a vehicle at or below it is put on it, its
    downward velocity stopped and its horizontal velocity held by friction (the plant cannot
    sink through the ground). Returns whether it touched (x is changed only then)."""
    if x[2] > ground_z_enu_m:
        return False
    x[2] = ground_z_enu_m
    x[5] = max(x[5], 0.0)
    x[3] = x[4] = 0.0
    return True
