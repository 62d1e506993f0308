"""The command-line forms of the scenario overrides (bridge/scenario/overrides.py ``apply_overrides``):
the disturbance options every command takes (flag, keyword, type, metavar, help) and the flag of
every other override key, so that a dict of overrides can be given back as flags (a campaign's
conditions to `formation run`, bridge/runs/conditions.py). The parsers are built from the same
table (bridge/cli/disturbance_args.py, bridge/cli/options.py).
"""
from __future__ import annotations

from sim.dryden import TURBULENCE_LEVELS

# (flag, Scenario.with_overrides keyword, type, metavar, help)
DISTURBANCE_OPTIONS = (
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
DISTURBANCE_KEYWORDS = tuple(key for _, key, _, _, _ in DISTURBANCE_OPTIONS)
# The flag of each other override key (`formation run`, `formation agent`); the repeated ones apart.
FLAGS = {"profile": "--profile", "duration_s": "--duration", "leader_kind": "--leader",
         "outer_rate_hz": "--outer-rate", "exchange": "--exchange", "net": "--net", "link_net": "--link-net",
         "controller": "--controller"}
REPEATED_FLAGS = {"partition": "--partition", "fault": "--fault", "controller_param": "--controller-param"}


def disturbance_flags(overrides: dict) -> list[str]:
    """The flags that give these overrides' disturbances (other keys are ignored)."""
    argv = []
    for flag, key, _, _, _ in DISTURBANCE_OPTIONS:
        if overrides.get(key) is not None:
            argv += [flag, repr(overrides[key]) if isinstance(overrides[key], float) else str(overrides[key])]
    return argv


def override_flags(overrides: dict) -> list[str]:
    """The command-line flags that give these overrides; ValueError for a key that has none."""
    argv: list[str] = []
    for name, value in overrides.items():
        if name in REPEATED_FLAGS:
            for item in value:
                argv += [REPEATED_FLAGS[name], str(item)]
        elif name in FLAGS:
            argv += [FLAGS[name], str(value)]
        elif name not in DISTURBANCE_KEYWORDS:
            raise ValueError(f"option {name!r} has no command-line flag")
    return argv + disturbance_flags(overrides)
