"""The inner loop of one vehicle: plant (4)-(5) and attitude law (36)-(38) at a fixed step.

This is the core of the simulated autopilot and of the reference simulator (the same
object in both). It holds the setpoint it was last given (zero-order hold) and reads
no clock: ``advance(n)`` moves it n steps of ``dt_s``.
"""
from __future__ import annotations

import numpy as np

from agents.attitude import AttitudeController, AttitudeGains
from agents.differentiator import DifferentiatorParams
from bridge.frames import nearest_euler, wrap_pi
from sim.vehicle import Rk4Integrator, VehicleParams, VehicleState


class InnerLoop:
    def __init__(self, params: VehicleParams, gains: AttitudeGains, diff: DifferentiatorParams,
                 initial: VehicleState, dt_s: float) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"inner step dt_s must be positive, got {dt_s}")
        self.params = params
        self.dt_s = float(dt_s)
        self._plant = Rk4Integrator(params)
        self._x = [float(v) for v in initial.as_array()]
        self.controller = AttitudeController(gains, params.angular_damping_per_s, params.inertia_kgm2,
                                             diff, tuple(self._x[6:9]))
        self.thrust_n = 0.0
        self.steps = 0

    @property
    def state(self) -> VehicleState:
        return VehicleState.from_array(np.array(self._x))

    @property
    def x(self) -> list[float]:
        """The raw 12-vector [p, v, att, att_rate] (a copy)."""
        return list(self._x)

    def reset(self, state: VehicleState) -> None:
        self._x = [float(v) for v in state.as_array()]
        self.controller.set_target(self._x[6:9])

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
            att = np.array([prev[c] + wrap_pi(float(att_rad[c]) - prev[c]) for c in range(3)])
        else:
            att = nearest_euler(att_rad, prev)
        self.controller.set_target(att, rate_ff_radps)
        self.thrust_n = float(thrust_n)
        return att

    def advance(self, n_steps: int) -> None:
        """n fixed steps: attitude law, then RK4 of the plant with thrust and moments held."""
        x, h, thrust = self._x, self.dt_s, self.thrust_n
        moments, step = self.controller.moments, self._plant.step
        for _ in range(n_steps):
            m_th, m_ps, m_ph = moments(x[6:9], x[9:12], h)
            x = step(x, thrust, m_th, m_ps, m_ph, h)
        self._x = x
        self.steps += n_steps
