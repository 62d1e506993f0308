"""Quadrotor model (1)-(5) of the paper, in the paper's frames.

Frames: inertial x East, y North, z Up (ENU); body x forward, y left, z up (FLU).
Attitude is the paper's Euler triple in the paper's order (theta pitch, psi yaw,
phi roll), with the rotation (1): R_I->B = Rx(phi)^T-style ZYX, so that the thrust
axis in the inertial frame is the third row of (1).

The model is pure: no I/O, no clocks. ``rk4_step`` is the fixed-step integrator
used by the inner loop; ``state_derivative`` is the plain numpy form of (4)-(5)
that the tests hold it against.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from agents.frames import rotation_from_euler
from agents.nominal import NominalVehicle

GRAVITY_MPS2 = 9.8  # Table 1


@dataclass(frozen=True)
class VehicleParams:
    """One airframe, Table 1 of the paper by default (SI units)."""

    mass_kg: float = 1.0
    gravity_mps2: float = GRAVITY_MPS2
    inertia_theta_kgm2: float = 1.466e-2  # J_theta (pitch)
    inertia_psi_kgm2: float = 2.848e-2  # J_psi (yaw)
    inertia_phi_kgm2: float = 1.466e-2  # J_phi (roll)
    drag_x_kgps: float = 6.579e-2  # k_x
    drag_y_kgps: float = 6.579e-2  # k_y
    drag_z_kgps: float = 0.054  # k_z
    damping_theta_kgmps: float = 0.01  # k_theta
    damping_psi_kgm2ps: float = 0.02  # k_psi
    damping_phi_kgmps: float = 0.01  # k_phi
    arm_theta_m: float = 0.025  # l_theta
    arm_phi_m: float = 0.025  # l_phi

    def __post_init__(self) -> None:
        for name, value in self.__dict__.items():
            if not math.isfinite(value):
                raise ValueError(f"vehicle parameter {name} must be finite, got {value}")
            if value <= 0.0 and name not in ("drag_x_kgps", "drag_y_kgps", "drag_z_kgps",
                                              "damping_theta_kgmps", "damping_psi_kgm2ps",
                                              "damping_phi_kgmps"):
                raise ValueError(f"vehicle parameter {name} must be positive, got {value}")
            if value < 0.0:
                raise ValueError(f"vehicle parameter {name} must not be negative, got {value}")

    @property
    def weight_n(self) -> float:
        return self.mass_kg * self.gravity_mps2

    @property
    def angular_damping_per_s(self) -> tuple[float, float, float]:
        """(k_theta l_theta / J_theta, k_psi / J_psi, k_phi l_phi / J_phi) of (35)."""
        return (self.damping_theta_kgmps * self.arm_theta_m / self.inertia_theta_kgm2,
                self.damping_psi_kgm2ps / self.inertia_psi_kgm2,
                self.damping_phi_kgmps * self.arm_phi_m / self.inertia_phi_kgm2)

    @property
    def inertia_kgm2(self) -> tuple[float, float, float]:
        """(J_theta, J_psi, J_phi)."""
        return (self.inertia_theta_kgm2, self.inertia_psi_kgm2, self.inertia_phi_kgm2)

    def nominal(self) -> NominalVehicle:
        """These values as the laws' model of the vehicle (agents/nominal.py): what a
        controller designed for exactly this airframe believes."""
        return NominalVehicle(self.mass_kg, self.gravity_mps2, (self.drag_x_kgps, self.drag_y_kgps, self.drag_z_kgps),
                              self.inertia_kgm2, self.angular_damping_per_s)


@dataclass(frozen=True)
class PlantSpec:
    """What the plant has beyond (4)-(5) and the laws' model, each off by default.

    thrust_constant_ratio: produced / commanded thrust and moments (a weaker motor < 1);
    thrust_lag_s: the time constant of the first-order lag from commanded to produced thrust
    and moments (0: none); drag_quadratic_kgpm: c_q of a drag force -c_q |v - w| (v - w), N
    per (m/s)^2, on top of the linear drag of (4) (0: none)."""

    thrust_constant_ratio: float = 1.0
    thrust_lag_s: float = 0.0
    drag_quadratic_kgpm: float = 0.0

    def __post_init__(self) -> None:
        for name, positive in (("thrust_constant_ratio", True), ("thrust_lag_s", False),
                               ("drag_quadratic_kgpm", False)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or (v <= 0.0 if positive else v < 0.0):
                raise ValueError(f"plant {name} must be a finite number {'> 0' if positive else '>= 0'}, got {v!r}")
            object.__setattr__(self, name, float(v))

    @property
    def enabled(self) -> bool:
        return self != PlantSpec()


def _vec3(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.shape != (3,):
        raise ValueError(f"{name} must have 3 components, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {arr.tolist()}")
    return arr


@dataclass(frozen=True)
class VehicleState:
    """Rigid-body state in the paper's frames.

    p_enu_m: position; v_enu_mps: velocity; att_rad: (theta, psi, phi);
    att_rate_radps: (theta_dot, psi_dot, phi_dot) -- Euler-angle rates, as in (5).
    """

    p_enu_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    v_enu_mps: np.ndarray = field(default_factory=lambda: np.zeros(3))
    att_rad: np.ndarray = field(default_factory=lambda: np.zeros(3))
    att_rate_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        for name in ("p_enu_m", "v_enu_mps", "att_rad", "att_rate_radps"):
            arr = _vec3(name, getattr(self, name))
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def as_array(self) -> np.ndarray:
        """The 12-vector [p, v, att, att_rate] the integrator works on."""
        return np.concatenate([self.p_enu_m, self.v_enu_mps, self.att_rad, self.att_rate_radps])

    @classmethod
    def from_array(cls, x) -> "VehicleState":
        x = np.asarray(x, dtype=float)
        if x.shape != (12,):
            raise ValueError(f"state vector must have 12 components, got shape {x.shape}")
        return cls(x[0:3].copy(), x[3:6].copy(), x[6:9].copy(), x[9:12].copy())

    @classmethod
    def of_vector(cls, x: np.ndarray) -> "VehicleState":
        """The state of a float64 12-vector [p, v, att, att_rate] the simulator made itself (the
        autopilot's plant state, a step's measured state), taken over as it is: the four fields
        are read-only views of it, so the caller hands over a fresh array it does not write again.

        Why not the constructor: this is on every outer step of an autopilot (its state and its
        report, several times per telemetry reply), where the constructor's per-field validation
        (asarray, shape, isfinite on four arrays) cost more than the step's physics. The values
        are the simulator's own, so only what the constructor guards against in them is checked,
        once, in a single sum: a non-finite value (a diverged plant) raises its ValueError."""
        if not math.isfinite(sum(x.tolist())):  # NaN and inf survive the sum (an overflow raises too)
            return cls(x[0:3], x[3:6], x[6:9], x[9:12])  # the constructor's ValueError, naming the field
        x.flags.writeable = False
        state = object.__new__(cls)
        setattr_ = object.__setattr__
        setattr_(state, "p_enu_m", x[0:3])
        setattr_(state, "v_enu_mps", x[3:6])
        setattr_(state, "att_rad", x[6:9])
        setattr_(state, "att_rate_radps", x[9:12])
        return state


@dataclass(frozen=True)
class VehicleInput:
    """Thrust T (N, along body z) and moments (M_theta, M_psi, M_phi) in N m, of (4)-(5)."""

    thrust_n: float
    moment_nm: tuple[float, float, float]


def state_derivative(x: np.ndarray, inp: VehicleInput, params: VehicleParams) -> np.ndarray:
    """d/dt [p, v, att, att_rate] from (4) and (5), written as the paper writes it."""
    p = params
    v = x[3:6]
    rate = x[9:12]
    accel = (np.array([0.0, 0.0, -p.mass_kg * p.gravity_mps2])
             + rotation_from_euler(x[6:9]) @ np.array([0.0, 0.0, inp.thrust_n])
             - np.array([p.drag_x_kgps, p.drag_y_kgps, p.drag_z_kgps]) * v) / p.mass_kg  # (4)
    damping = np.array([p.damping_theta_kgmps * p.arm_theta_m, p.damping_psi_kgm2ps,
                        p.damping_phi_kgmps * p.arm_phi_m])
    ang_accel = (-damping * rate + np.asarray(inp.moment_nm)) / np.array(p.inertia_kgm2)  # (5)
    return np.concatenate([v, accel, rate, ang_accel])


class Rk4Integrator:
    """Fixed-step classical RK4 for (4)-(5) with the input held over the step.

    Written out in scalars: this is the simulator's hot loop (one call per inner step
    per vehicle), and plain floats are several times faster than small numpy arrays.
    """

    __slots__ = ("_kx", "_ky", "_kz", "_cth", "_cps", "_cph", "_inv_m", "_g",
                 "_inv_jth", "_inv_jps", "_inv_jph")

    def __init__(self, params: VehicleParams) -> None:
        m = params.mass_kg
        self._inv_m = 1.0 / m
        self._kx = params.drag_x_kgps / m
        self._ky = params.drag_y_kgps / m
        self._kz = params.drag_z_kgps / m
        self._g = params.gravity_mps2
        self._cth, self._cps, self._cph = params.angular_damping_per_s
        self._inv_jth = 1.0 / params.inertia_theta_kgm2
        self._inv_jps = 1.0 / params.inertia_psi_kgm2
        self._inv_jph = 1.0 / params.inertia_phi_kgm2

    @property
    def coefficients(self) -> tuple[float, ...]:
        """(k_x/m, k_y/m, k_z/m, g, c_theta, c_psi, c_phi, 1/m, 1/J_theta, 1/J_psi, 1/J_phi), as ``step`` uses them."""
        return (self._kx, self._ky, self._kz, self._g, self._cth, self._cps, self._cph,
                self._inv_m, self._inv_jth, self._inv_jps, self._inv_jph)

    def step(self, x: list[float], thrust_n: float, m_theta: float, m_psi: float,
             m_phi: float, h: float) -> list[float]:
        """Advance the 12-vector x = [p, v, att, att_rate] by h seconds; returns a new list.

        The four evaluations of (4) are written out in place (no inner function, no
        tuples); ``sim.inner_loop.InnerLoop.advance`` inlines the same arithmetic.
        """
        kx, ky, kz, g = self._kx, self._ky, self._kz, self._g
        cth, cps, cph = self._cth, self._cps, self._cph
        a_t = thrust_n * self._inv_m
        b_th = m_theta * self._inv_jth
        b_ps = m_psi * self._inv_jps
        b_ph = m_phi * self._inv_jph
        sin, cos = math.sin, math.cos
        px, py, pz, vx, vy, vz, th, ps, ph, wth, wps, wph = x
        hh = 0.5 * h
        # (4): thrust along the third row of (1), gravity, linear drag; (5): damped Euler rates.
        # Stage 1
        st, ct, sp, cp, sf, cf = sin(th), cos(th), sin(ps), cos(ps), sin(ph), cos(ph)
        cfst = cf * st
        ax1 = a_t * (cfst * cp + sf * sp) - kx * vx
        ay1 = a_t * (cfst * sp - sf * cp) - ky * vy
        az1 = a_t * cf * ct - g - kz * vz
        dth1 = b_th - cth * wth
        dps1 = b_ps - cps * wps
        dph1 = b_ph - cph * wph
        # Stage 2
        vx2 = vx + hh * ax1
        vy2 = vy + hh * ay1
        vz2 = vz + hh * az1
        wth2 = wth + hh * dth1
        wps2 = wps + hh * dps1
        wph2 = wph + hh * dph1
        t = th + hh * wth
        u = ps + hh * wps
        f = ph + hh * wph
        st, ct, sp, cp, sf, cf = sin(t), cos(t), sin(u), cos(u), sin(f), cos(f)
        cfst = cf * st
        ax2 = a_t * (cfst * cp + sf * sp) - kx * vx2
        ay2 = a_t * (cfst * sp - sf * cp) - ky * vy2
        az2 = a_t * cf * ct - g - kz * vz2
        dth2 = b_th - cth * wth2
        dps2 = b_ps - cps * wps2
        dph2 = b_ph - cph * wph2
        # Stage 3
        vx3 = vx + hh * ax2
        vy3 = vy + hh * ay2
        vz3 = vz + hh * az2
        wth3 = wth + hh * dth2
        wps3 = wps + hh * dps2
        wph3 = wph + hh * dph2
        t = th + hh * wth2
        u = ps + hh * wps2
        f = ph + hh * wph2
        st, ct, sp, cp, sf, cf = sin(t), cos(t), sin(u), cos(u), sin(f), cos(f)
        cfst = cf * st
        ax3 = a_t * (cfst * cp + sf * sp) - kx * vx3
        ay3 = a_t * (cfst * sp - sf * cp) - ky * vy3
        az3 = a_t * cf * ct - g - kz * vz3
        dth3 = b_th - cth * wth3
        dps3 = b_ps - cps * wps3
        dph3 = b_ph - cph * wph3
        # Stage 4
        vx4 = vx + h * ax3
        vy4 = vy + h * ay3
        vz4 = vz + h * az3
        wth4 = wth + h * dth3
        wps4 = wps + h * dps3
        wph4 = wph + h * dph3
        t = th + h * wth3
        u = ps + h * wps3
        f = ph + h * wph3
        st, ct, sp, cp, sf, cf = sin(t), cos(t), sin(u), cos(u), sin(f), cos(f)
        cfst = cf * st
        ax4 = a_t * (cfst * cp + sf * sp) - kx * vx4
        ay4 = a_t * (cfst * sp - sf * cp) - ky * vy4
        az4 = a_t * cf * ct - g - kz * vz4
        dth4 = b_th - cth * wth4
        dps4 = b_ps - cps * wps4
        dph4 = b_ph - cph * wph4
        h6 = h / 6.0
        return [
            px + h6 * (vx + 2.0 * (vx2 + vx3) + vx4),
            py + h6 * (vy + 2.0 * (vy2 + vy3) + vy4),
            pz + h6 * (vz + 2.0 * (vz2 + vz3) + vz4),
            vx + h6 * (ax1 + 2.0 * (ax2 + ax3) + ax4),
            vy + h6 * (ay1 + 2.0 * (ay2 + ay3) + ay4),
            vz + h6 * (az1 + 2.0 * (az2 + az3) + az4),
            th + h6 * (wth + 2.0 * (wth2 + wth3) + wth4),
            ps + h6 * (wps + 2.0 * (wps2 + wps3) + wps4),
            ph + h6 * (wph + 2.0 * (wph2 + wph3) + wph4),
            wth + h6 * (dth1 + 2.0 * (dth2 + dth3) + dth4),
            wps + h6 * (dps1 + 2.0 * (dps2 + dps3) + dps4),
            wph + h6 * (dph1 + 2.0 * (dph2 + dph3) + dph4),
        ]
