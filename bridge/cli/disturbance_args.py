"""The disturbance options every command takes, on top of the scenario's [plant] and
[disturbance] sections: parsed here once, turned into ``Scenario.with_overrides`` keywords
(a run's configuration holds them: bridge/swarm/config.py RunConfig.disturbances), and back into
flags (a campaign's conditions, bridge/cli/options.py ``option_argv``).
"""
from __future__ import annotations

import argparse

from sim.dryden import TURBULENCE_LEVELS

# (flag, Scenario.with_overrides keyword, type, metavar, help)
OPTIONS = (
    ("--wind", "wind_mps", float, "MPS",
     "mean wind speed (horizontal; along the scenario's wind, or from the west: toward +x)"),
    ("--wind-from-deg", "wind_from_deg", float, "DEG", "where the wind comes from, degrees clockwise from North"),
    ("--turbulence", "turbulence", str, None, "Dryden turbulence (MIL-F-8785C): " + " | ".join(TURBULENCE_LEVELS)),
    ("--mass-ratio", "mass_ratio", float, "R", "every plant's mass over the mass the controllers use"),
    ("--thrust-lag-ms", "thrust_lag_ms", float, "T", "time constant of the rotors' thrust and torque lag, ms"),
    ("--pos-noise-m", "pos_noise_m", float, "S", "white noise on the reported position, m per axis"),
    ("--vel-noise-mps", "vel_noise_mps", float, "S", "white noise on the reported velocity, m/s per axis"),
    ("--att-noise-rad", "att_noise_rad", float, "S", "white noise on the reported attitude, rad per angle"),
    ("--drag-quadratic", "drag_quadratic_kgpm", float, "CQ", "quadratic drag c_q |v - w| (v - w) of every plant, kg/m"),
    ("--seed", "seed", int, "N", "seed of the turbulence and the sensor noise"),
)
KEYWORDS = tuple(key for _, key, _, _, _ in OPTIONS)


def add_disturbance_arguments(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("disturbances (on top of the scenario's [plant] and [disturbance])")
    for flag, key, kind, metavar, text in OPTIONS:
        if flag == "--turbulence":
            g.add_argument(flag, dest=key, choices=TURBULENCE_LEVELS, default=None, help=text)
        else:
            g.add_argument(flag, dest=key, type=kind, metavar=metavar, default=None, help=text)


def disturbance_overrides(args: argparse.Namespace) -> dict:
    """The disturbance options given, as ``Scenario.with_overrides`` keywords."""
    return {key: getattr(args, key) for key in KEYWORDS if getattr(args, key, None) is not None}


def disturbance_flags(overrides: dict) -> list[str]:
    """The flags that give these overrides (other keys are ignored)."""
    argv = []
    for flag, key, _, _, _ in OPTIONS:
        if overrides.get(key) is not None:
            argv += [flag, repr(overrides[key]) if isinstance(overrides[key], float) else str(overrides[key])]
    return argv
