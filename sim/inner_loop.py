"""The inner loop of one vehicle: plant (4)-(5) and attitude law (36)-(38) at a fixed step.

This is the core of the simulated autopilot and of the reference simulator (the same
object in both). It holds the setpoint it was last given (zero-order hold) and reads
no clock: ``advance(n)`` moves it n steps of ``dt_s``.

The plant is the truth (``params``, sim/vehicle.py, and ``plant``, sim/plant.py); the attitude
law is designed for ``model`` (the laws' nominal vehicle). Beyond (4)-(5), and each off by
default: the drag acts on the air-relative velocity v - w, with the wind w of a ``WindField``
(sampled every ``wind_steps`` inner steps, held between); a thrust-constant ratio scales the
produced thrust and moments; the produced thrust and moments follow the commanded ones through
a first-order lag; a quadratic drag term c_q |v - w| (v - w) adds to the linear one.

``advance`` is the simulator's hot loop (one pass per inner step per vehicle), so it runs
compiled: ``advance_kernel`` (sim/inner_kernel.py), bit for bit the interpreted laws composed.
"""
from __future__ import annotations

import math

import numpy as np

from agents.attitude import AttitudeController, AttitudeGains
from agents.differentiator import DifferentiatorParams
from agents.frames import nearest_euler_xyz, wrap_pi
from agents.nominal import NominalVehicle
from sim.inner_kernel import (
    C_INV_J, C_INV_M, N_CONSTANTS, S_LAG, S_TARGET, S_WIND, S_X, S_Z, STATE_SIZE, X_SIZE, advance_kernel,
)
from sim.vehicle import PlantSpec, Rk4Integrator, VehicleParams, VehicleState
from sim.wind import WindField



class InnerLoop:
    """One vehicle: the plant ``params`` (its truth) and ``plant`` (what (4)-(5) leave out: a
    thrust-constant ratio, rotor lag, quadratic drag) in the wind of ``wind`` (None: still air),
    under the attitude law, which is designed for ``model`` (its nominal constants; by default
    exactly the plant's). ``wind_steps``: inner steps per wind sample (the outer period)."""

    def __init__(self, params: VehicleParams, gains: AttitudeGains, diff: DifferentiatorParams,
                 initial: VehicleState, dt_s: float, model: NominalVehicle | None = None,
                 plant: PlantSpec | None = None, wind: WindField | None = None, wind_steps: int = 1) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"inner step dt_s must be positive, got {dt_s}")
        if int(wind_steps) < 1:
            raise ValueError(f"wind_steps must be at least 1, got {wind_steps}")
        self.params = params
        self.model = model or params.nominal()
        self.plant = plant or PlantSpec()
        self.wind = wind
        self.wind_steps = int(wind_steps)
        self.dt_s = float(dt_s)
        self._plant = Rk4Integrator(params)
        x0 = [float(v) for v in initial.as_array()]
        self.controller = AttitudeController(gains, self.model.angular_damping_per_s, self.model.inertia_kgm2,
                                             diff, tuple(x0[6:9]))
        # Fixed at construction: plant coefficients, law gains, differentiator constants, h, then
        # the rotor lag's and quadratic drag's. The thrust-constant ratio scales 1/m and 1/J (the
        # produced thrust and moments); at 1.0 they are the plant's own, to the bit.
        coef = list(self._plant.coefficients)
        k = self.plant.thrust_constant_ratio
        for i in (C_INV_M, C_INV_J, C_INV_J + 1, C_INV_J + 2):  # 1/m, 1/J_theta, 1/J_psi, 1/J_phi
            coef[i] = coef[i] * k
        tau = self.plant.thrust_lag_s
        decay = math.exp(-self.dt_s / tau) if tau > 0.0 else 0.0
        mean = tau / self.dt_s * (1.0 - decay) if tau > 0.0 else 0.0
        cq = self.plant.drag_quadratic_kgpm / params.mass_kg
        self._constants = np.array(tuple(coef) + self.controller.constants
                                   + self.controller.differentiator.constants + (self.dt_s,)
                                   + (1.0 if tau > 0.0 else 0.0, decay, mean, 1.0 if cq > 0.0 else 0.0, cq))
        assert self._constants.shape == (N_CONSTANTS,)
        d = self.controller.differentiator
        self._s = np.zeros(STATE_SIZE)
        self._s[S_X:S_X + X_SIZE] = x0
        self._s[S_Z:S_TARGET] = d.z1 + d.z2 + d.z3
        self._s[S_TARGET:S_TARGET + 3] = self.controller.target
        # The rotors start producing the vehicle's hover thrust (it spawns hovering, held).
        self._s[S_LAG] = params.weight_n / k
        # The read-only view ``state_vector`` hands out, made once: setting the flag costs more than
        # the view, and it is read several times per outer step (the kernel writes _s in place).
        self._x_view = self._s[S_X:S_X + X_SIZE]
        self._x_view.flags.writeable = False
        self.thrust_n = 0.0
        self.steps = 0

    @property
    def state(self) -> VehicleState:
        """The plant's state now (its fields views of a fresh copy: ``VehicleState.of_vector``)."""
        return VehicleState.of_vector(self._s[S_X:S_X + X_SIZE].copy())

    @property
    def x(self) -> list[float]:
        """The raw 12-vector [p, v, att, att_rate] (a copy)."""
        return self._s[S_X:S_X + X_SIZE].tolist()

    @property
    def state_vector(self) -> np.ndarray:
        """The raw 12-vector [p, v, att, att_rate] as a read-only view: valid until the next
        ``advance`` or ``reset`` (the simulator's hot path; ``x`` is the copy)."""
        return self._x_view

    @property
    def differentiator_state(self) -> tuple[list[float], list[float], list[float]]:
        """The differentiator's (z1, z2, z3), each (theta, psi, phi): the desired attitude and
        its rate and acceleration estimates (a copy)."""
        z = self._s[S_Z:S_TARGET].tolist()
        return z[0:3], z[3:6], z[6:9]

    @property
    def produced_thrust_n(self) -> float:
        """The thrust the rotors produce now, N: the held command through the lag (if any) and
        the thrust-constant ratio."""
        held = self._s[S_LAG] if self.plant.thrust_lag_s > 0.0 else self.thrust_n
        return float(held * self.plant.thrust_constant_ratio)

    @property
    def wind_enu_mps(self) -> tuple[float, float, float]:
        """The wind now (ENU, m/s): the sample the next step flies in (still air: zeros)."""
        if self.wind is None:
            return 0.0, 0.0, 0.0
        return self.wind.velocity_enu(self.steps // self.wind_steps)

    def reset(self, state: VehicleState) -> None:
        self._s[S_X:S_X + X_SIZE] = state.as_array()
        self.controller.set_target(self._s[6:9].tolist())

    def set_attitude_target(self, att_rad, thrust_n: float, rate_ff_radps=None,
                            keep_branch: bool = False) -> np.ndarray:
        """Hold a new setpoint: an Euler triple of the desired rotation and a thrust in N.

        By default the triple may be either of the rotation's two (as decoded from a
        quaternion) and is moved to the one nearest the previous target. keep_branch: the
        triple is the outer loop's own (34) output, kept as it is up to 2 pi per angle; the
        ideal profile's pitch goes past 90 degrees, where the two branches meet and a
        quaternion cannot say which one the outer loop meant. Either way the target the
        differentiator sees is continuous. Returns the triple used.
        """
        prev = self.controller.target
        if keep_branch:
            a0, a1, a2 = (att_rad.tolist() if type(att_rad) is np.ndarray else att_rad)
            p0, p1, p2 = prev
            att = [p0 + wrap_pi(a0 - p0), p1 + wrap_pi(a1 - p1), p2 + wrap_pi(a2 - p2)]
        else:
            att = list(nearest_euler_xyz(att_rad, prev))
        self.controller.set_target(att, rate_ff_radps)
        self.thrust_n = float(thrust_n)
        return np.array(att)

    def _hold(self) -> None:
        """Copy the held setpoint (controller.target, controller.rate_ff, thrust_n) into the
        kernel's state vector."""
        ctl = self.controller
        (t0, t1, t2), ff = ctl.target, ctl.rate_ff
        if ff is None:
            self._s[S_TARGET:S_WIND] = (t0, t1, t2, 0.0, 0.0, 0.0, self.thrust_n, 0.0)
        else:
            self._s[S_TARGET:S_WIND] = (t0, t1, t2, ff[0], ff[1], ff[2], self.thrust_n, 1.0)

    def advance(self, n_steps: int) -> None:
        """n fixed steps: attitude law, then RK4 of the plant with thrust and moments held (and
        the wind, sample by sample)."""
        if n_steps <= 0:
            return
        self._hold()
        if self.wind is None:
            advance_kernel(self._constants, self._s, n_steps)
            self.steps += n_steps
            return
        left = n_steps
        while left > 0:
            j, phase = divmod(self.steps, self.wind_steps)
            n = min(left, self.wind_steps - phase)
            self._s[S_WIND:S_LAG] = self.wind.velocity_enu(j)
            advance_kernel(self._constants, self._s, n)
            self.steps += n
            left -= n
