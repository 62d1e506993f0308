"""A Monte Carlo run's perturbed scenario: the followers' initial positions and velocities and
their observers' initial position estimates moved by Gaussian draws, as a pure function of the
run's seed.

Run i of a study of seed S has the seed ``run_seed(S, i)``; that one number gives the run's
perturbation (here), its turbulence and sensor noise (the scenario's ``disturbance.seed``) and its
network draws, so that `formation simulate SCENARIO --seed <run seed>` with the same spreads
replays the run alone (bridge/runs/montecarlo.py).

Follower k's draw is row 0 of its own stream of standard normals (sim/random_streams.py,
``STREAM_PERTURBATION``, vehicle k): nine numbers, position (x, y, z), velocity, observer estimate,
each scaled by its spread. A spread of zero leaves that part as the scenario has it, and the
others draw the same numbers whatever it is; a follower's draw does not depend on how many
followers the scenario has.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from sim.random_streams import STREAM_PERTURBATION, NormalTable, check_seed
from sim.scenario import Scenario, ScenarioError
from sim.vehicle import VehicleState

DRAW_WIDTH = 9  # position, velocity, observer estimate: three axes each


@dataclass(frozen=True)
class Spread:
    """Standard deviations of the Gaussian perturbation, per axis: the followers' initial
    position (m) and velocity (m/s), and their observers' initial position estimate (m)."""

    position_m: float = 0.0
    velocity_mps: float = 0.0
    observer_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("position_m", "velocity_mps", "observer_m"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ScenarioError(f"spread {name} must be a finite number >= 0, got {value!r}")
            object.__setattr__(self, name, float(value))

    @property
    def zero(self) -> bool:
        """Nothing is perturbed."""
        return self.position_m == 0.0 and self.velocity_mps == 0.0 and self.observer_m == 0.0


@dataclass(frozen=True)
class Perturbation:
    """What one run drew, per follower (in the scenario's order of ``labels``): (N, 3) arrays
    added to the initial position (m), velocity (m/s) and observer estimate (m)."""

    labels: tuple[int, ...]
    position_m: np.ndarray
    velocity_mps: np.ndarray
    observer_m: np.ndarray


def run_seed(study_seed: int, index: int) -> int:
    """The seed of run ``index`` of the study of seed ``study_seed``: a hash of the two
    (numpy's SeedSequence), so that neighbouring studies share no run."""
    if isinstance(index, bool) or not isinstance(index, (int, np.integer)) or index < 0:
        raise ValueError(f"run index must be a non-negative integer, got {index!r}")
    state = np.random.SeedSequence(check_seed(study_seed), spawn_key=(int(index),)).generate_state(1, np.uint32)
    return int(state[0])


def draw(s: Scenario, spread: Spread, seed: int) -> Perturbation:
    """The perturbation of the run of this seed (pure: the same numbers every time)."""
    labels = tuple(f.label for f in s.followers)
    rows = np.array([NormalTable(seed, label, STREAM_PERTURBATION, DRAW_WIDTH).row(0) for label in labels])
    rows = rows.reshape(len(labels), 3, 3)
    scaled = rows * np.array([spread.position_m, spread.velocity_mps, spread.observer_m])[None, :, None] + 0.0
    return Perturbation(labels, scaled[:, 0], scaled[:, 1], scaled[:, 2])  # + 0.0: no -0.0 for a zero spread


def perturbed(s: Scenario, spread: Spread, seed: int | None = None) -> tuple[Scenario, Perturbation]:
    """The scenario with its followers' initial states and observer estimates perturbed by the
    draw of ``seed`` (default: the scenario's disturbance seed, so that one seed names the whole
    run), and the draw. A zero spread returns the scenario itself."""
    seed = s.disturbance.seed if seed is None else check_seed(seed)
    p = draw(s, spread, seed)
    if spread.zero:
        return s, p
    followers = []
    for n, f in enumerate(s.followers):
        x = f.initial
        initial = VehicleState(x.p_enu_m + p.position_m[n], x.v_enu_mps + p.velocity_mps[n], x.att_rad,
                               x.att_rate_radps)
        followers.append(dataclasses.replace(f, initial=initial, observer_p0_m=f.observer_p0_m + p.observer_m[n]))
    return dataclasses.replace(s, followers=tuple(followers)), p
