"""Every frame conversion of the project, in one place.

Paper frames (inside sim/ and agents/): inertial ENU (x East, y North, z Up), body FLU
(x forward, y left, z up), Euler triple att = (theta pitch, psi yaw, phi roll) with
R_B->I = Rz(psi) Ry(theta) Rx(phi), the transpose of (1).

Wire frames (MAVLink): local NED, body FRD, quaternion q = (w, x, y, z) of the body
attitude, v_ned = R(q) v_frd (PX4's convention). Consequences, with the same triple:
roll_frd = phi, pitch_frd = -theta, yaw_ned = pi/2 - psi; (x_N, y_E, z_D) = (y, x, -z).

Pure numpy/math; every function has a round-trip test.
"""
from __future__ import annotations

import math

import numpy as np

# Both are their own inverse.
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
FLU_TO_FRD = np.diag([1.0, -1.0, -1.0])
_F8 = np.dtype(np.float64)


def _floats3(a) -> tuple[float, float, float] | list[float]:
    """The three Python floats of a 3-vector, as ``(float(c) for c in a)`` gives them (a float64
    (3,) array by ``tolist``: these run on every setpoint and telemetry message, where the
    per-element float() of an array costs more than the arithmetic)."""
    if type(a) is np.ndarray and a.dtype is _F8 and a.shape == (3,):
        return a.tolist()
    x, y, z = map(float, a)
    return x, y, z


def _plain_floats3(v):
    """(x, y, z) of a float64 (3,) array or of a tuple of three Python floats; None for anything
    else (which the callers leave to numpy, with numpy's conversions and errors)."""
    if type(v) is np.ndarray:
        return v.tolist() if v.dtype is _F8 and v.shape == (3,) else None
    if type(v) is tuple and len(v) == 3:
        x, y, z = v
        if type(x) is float and type(y) is float and type(z) is float:
            return v
    return None


def _exact_permutation(x: float, y: float, z: float) -> bool:
    """Whether the signed permutation of a matrix product (ENU_TO_NED, FLU_TO_FRD) may be taken
    as it is: each row of such a matrix has one +-1 and two zeros, so the product's component is
    that one term plus two signed zeros, which is the term itself unless it is a zero (the sum's
    sign of zero then depends on the others) or a value is not finite (0 * inf is NaN). All three
    nonzero and the product finite: the plain permutation is bit for bit the matrix product."""
    p = x * y * z
    return p != 0.0 and p - p == 0.0


def wrap_pi(angle_rad: float) -> float:
    """Wrap to [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def rotation_from_euler(att_rad) -> np.ndarray:
    """R_B->I (FLU to ENU) of the paper's triple (theta, psi, phi): the transpose of (1)."""
    th, ps, ph = (float(a) for a in att_rad)
    ct, st = math.cos(th), math.sin(th)
    cp, sp = math.cos(ps), math.sin(ps)
    cf, sf = math.cos(ph), math.sin(ph)
    r_i_to_b = np.array([  # (1)
        [ct * cp, ct * sp, -st],
        [sf * st * cp - cf * sp, sf * st * sp + cf * cp, sf * ct],
        [cf * st * cp + sf * sp, cf * st * sp - sf * cp, cf * ct],
    ])
    return r_i_to_b.T


def quaternion_from_rotation(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (w, x, y, z), w >= 0, of a rotation matrix (Shepperd's method)."""
    r = np.asarray(r, dtype=float)
    tr = r[0, 0] + r[1, 1] + r[2, 2]
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        q = [0.25 * s, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
    elif r[0, 0] > r[1, 1] and r[0, 0] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [(r[2, 1] - r[1, 2]) / s, 0.25 * s, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
    elif r[1, 1] > r[2, 2]:
        s = 2.0 * math.sqrt(1.0 + r[1, 1] - r[0, 0] - r[2, 2])
        q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, 0.25 * s, (r[1, 2] + r[2, 1]) / s]
    else:
        s = 2.0 * math.sqrt(1.0 + r[2, 2] - r[0, 0] - r[1, 1])
        q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[0] < 0.0 else q


def rotation_from_quaternion(q) -> np.ndarray:
    """Rotation matrix of a quaternion (w, x, y, z); raises on a zero or non-finite one."""
    q = np.asarray(q, dtype=float)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"quaternion must be 4 finite numbers, got {q.tolist()}")
    n = float(np.linalg.norm(q))
    if n < 1e-6:
        raise ValueError("quaternion has zero norm")
    w, x, y, z = q / n
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def rotation_ned_frd_from_enu_flu(r_enu_flu: np.ndarray) -> np.ndarray:
    return ENU_TO_NED @ np.asarray(r_enu_flu, dtype=float) @ FLU_TO_FRD


def rotation_enu_flu_from_ned_frd(r_ned_frd: np.ndarray) -> np.ndarray:
    return ENU_TO_NED @ np.asarray(r_ned_frd, dtype=float) @ FLU_TO_FRD


def _quaternion_zyx(yaw: float, pitch: float, roll: float) -> tuple[float, float, float, float]:
    """Quaternion (w >= 0) of Rz(yaw) Ry(pitch) Rx(roll), in closed form, as four floats."""
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    w, x, y, z = (cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                  cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy)
    return (-w, -x, -y, -z) if w < 0.0 else (w, x, y, z)  # the same negation as an array's


def quaternion_ned_frd_from_euler(att_rad) -> np.ndarray:
    """The wire quaternion (w, x, y, z), FRD to NED, of the paper's triple.

    Closed form (it is on every setpoint and every telemetry message): the NED/FRD ZYX
    triple of (theta, psi, phi) is (yaw pi/2 - psi, pitch -theta, roll phi), see the module
    docstring; equal to quaternion_from_rotation(rotation_ned_frd_from_enu_flu(...)).
    """
    return np.array(quaternion_ned_frd_from_euler_wxyz(att_rad))


def quaternion_ned_frd_from_euler_wxyz(att_rad) -> tuple[float, float, float, float]:
    """``quaternion_ned_frd_from_euler`` as a tuple of floats (the setpoint and telemetry
    packers take floats: no array made and taken apart again)."""
    th, ps, ph = _floats3(att_rad)
    return _quaternion_zyx(math.pi / 2.0 - ps, -th, ph)


def euler_from_quaternion_ned_frd(q_ned_frd, reference_att_rad=None) -> np.ndarray:
    """The paper's triple of a wire quaternion, on the branch nearest reference_att_rad
    (theta in [-pi/2, pi/2] without one). Raises ValueError on a zero or non-finite q."""
    return np.array(euler_from_quaternion_ned_frd_xyz(q_ned_frd, reference_att_rad))


def euler_from_quaternion_ned_frd_xyz(q_ned_frd, reference_att_rad=None) -> tuple[float, float, float]:
    """``euler_from_quaternion_ned_frd`` as a tuple of floats (the autopilot's setpoint path)."""
    w, x, y, z = map(float, q_ned_frd) if len(q_ned_frd) == 4 else (math.nan,) * 4
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not math.isfinite(n):
        raise ValueError(f"quaternion must be 4 finite numbers, got {[w, x, y, z]}")
    if n < 1e-6:
        raise ValueError("quaternion has zero norm")
    w, x, y, z = w / n, x / n, y / n, z / n
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    att = (-pitch, wrap_pi(math.pi / 2.0 - yaw), roll)
    return att if reference_att_rad is None else nearest_euler_xyz(att, reference_att_rad)


def nearest_euler(att_rad, reference_att_rad) -> np.ndarray:
    """Of the Euler triples of one rotation, the one nearest the reference.

    A ZYX rotation has two triples, (theta, psi, phi) and (pi - theta, psi + pi, phi + pi),
    each defined up to 2 pi per angle. Setpoints past 90 degrees of pitch (the ideal profile
    may ask for them) stay continuous only if the branch follows the previous value.
    """
    return np.array(nearest_euler_xyz(att_rad, reference_att_rad))


def nearest_euler_xyz(att_rad, reference_att_rad) -> tuple[float, float, float]:
    """``nearest_euler`` as a tuple of floats (on every setpoint of the autopilot)."""
    r0, r1, r2 = _floats3(reference_att_rad)
    th, ps, ph = _floats3(att_rad)
    a = (r0 + wrap_pi(th - r0), r1 + wrap_pi(ps - r1), r2 + wrap_pi(ph - r2))
    b = (r0 + wrap_pi(math.pi - th - r0), r1 + wrap_pi(ps + math.pi - r1), r2 + wrap_pi(ph + math.pi - r2))
    da = (a[0] - r0) ** 2 + (a[1] - r1) ** 2 + (a[2] - r2) ** 2
    db = (b[0] - r0) ** 2 + (b[1] - r1) ** 2 + (b[2] - r2) ** 2
    return a if da <= db else b


def euler_ned_from_paper(att_rad) -> tuple[float, float, float]:
    """(roll_frd, pitch_frd, yaw_ned) in radians, as ATTITUDE carries them."""
    th, ps, ph = _floats3(att_rad)
    return (wrap_pi(ph), wrap_pi(-th), wrap_pi(math.pi / 2.0 - ps))


def euler_paper_from_ned(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Inverse of euler_ned_from_paper: (theta, psi, phi)."""
    return np.array([-pitch_rad, wrap_pi(math.pi / 2.0 - yaw_rad), roll_rad])


def vector_ned_from_enu(v_enu) -> np.ndarray:
    """A position, velocity or acceleration: (N, E, D) = (y, x, -z)."""
    return _swap_xy_negate_z(v_enu)


def vector_enu_from_ned(v_ned) -> np.ndarray:
    return _swap_xy_negate_z(v_ned)


def ned_from_enu_xyz(x: float, y: float, z: float) -> tuple[float, float, float]:
    """``vector_ned_from_enu`` (and ``vector_enu_from_ned``: its own inverse) on three floats,
    as a tuple: (y, x, -z), where "+ 0.0" and "0.0 -" give a zero component the signed zero the
    matrix product gives for the finite values of telemetry (the hot MAVLink path, both ends)."""
    return y + 0.0, x + 0.0, 0.0 - z


def frd_from_flu_xyz(x: float, y: float, z: float) -> tuple[float, float, float]:
    """``rates_frd_from_flu`` on three floats, as a tuple: (x, -y, -z), zeros as ned_from_enu_xyz."""
    return x + 0.0, 0.0 - y, 0.0 - z


def _swap_xy_negate_z(v) -> np.ndarray:
    """ENU_TO_NED @ v: the permutation itself where it is the product bit for bit (on every
    telemetry message both ways), else the product (a zero or non-finite component, or not a
    plain 3-vector: its shape errors are the product's)."""
    xyz = _plain_floats3(v)
    if xyz is not None and _exact_permutation(*xyz):
        x, y, z = xyz
        return np.array((y, x, -z))
    return ENU_TO_NED @ np.asarray(v, dtype=float)


def rates_frd_from_flu(w_flu) -> np.ndarray:
    """A body-frame vector (angular rate, moment) from FLU to FRD."""
    return _negate_yz(w_flu)


def rates_flu_from_frd(w_frd) -> np.ndarray:
    return _negate_yz(w_frd)


def _negate_yz(w) -> np.ndarray:
    """FLU_TO_FRD @ w, as ``_swap_xy_negate_z`` does ENU_TO_NED's."""
    xyz = _plain_floats3(w)
    if xyz is not None and _exact_permutation(*xyz):
        x, y, z = xyz
        return np.array((x, -y, -z))
    return FLU_TO_FRD @ np.asarray(w, dtype=float)


def body_rates_flu_from_euler_rates(att_rad, att_rate_radps) -> np.ndarray:
    """Body angular rate (FLU) of Euler-angle rates (theta_dot, psi_dot, phi_dot), ZYX kinematics."""
    th, _, ph = _floats3(att_rad)
    dth, dps, dph = _floats3(att_rate_radps)
    p = dph - math.sin(th) * dps
    q = math.cos(ph) * dth + math.sin(ph) * math.cos(th) * dps
    r = -math.sin(ph) * dth + math.cos(ph) * math.cos(th) * dps
    return np.array([p, q, r])


def euler_rates_from_body_rates_flu(att_rad, w_flu) -> np.ndarray:
    """Inverse of body_rates_flu_from_euler_rates (singular at theta = +-pi/2)."""
    th, _, ph = (float(a) for a in att_rad)
    p, q, r = (float(a) for a in w_flu)
    ct = math.cos(th)
    if abs(ct) < 1e-9:
        raise ValueError("Euler rates are undefined at pitch +-90 degrees")
    dps = (math.sin(ph) * q + math.cos(ph) * r) / ct
    dth = math.cos(ph) * q - math.sin(ph) * r
    dph = p + math.sin(th) * dps
    return np.array([dth, dps, dph])


EARTH_RADIUS_M = 6378137.0  # WGS-84 equatorial radius; flat-earth conversion (docs/design/frames-ids-ports.md)


def geodetic_from_enu(p_enu_m, lat0_deg: float, lon0_deg: float, alt0_m: float) -> tuple[float, float, float]:
    """(lat_deg, lon_deg, alt_m AMSL) of a local ENU position about a geodetic origin (flat earth)."""
    e, n, u = (float(v) for v in p_enu_m)
    lat = lat0_deg + math.degrees(n / EARTH_RADIUS_M)
    lon = lon0_deg + math.degrees(e / (EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))))
    return lat, lon, alt0_m + u


def enu_from_geodetic(lat_deg: float, lon_deg: float, alt_m: float, lat0_deg: float, lon0_deg: float,
                      alt0_m: float) -> np.ndarray:
    """Inverse of geodetic_from_enu."""
    n = math.radians(lat_deg - lat0_deg) * EARTH_RADIUS_M
    e = math.radians(lon_deg - lon0_deg) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
    return np.array([e, n, alt_m - alt0_m])


def local_from_swarm_xyz(x: float, y: float, z: float, origin_enu_m) -> tuple[float, float, float]:
    """A swarm-frame ENU position in a vehicle's local ENU frame whose origin sits at
    ``origin_enu_m`` (swarm ENU, m): the difference, on floats (the hot path). An origin at
    (0, 0, 0) gives back exactly the same numbers."""
    ox, oy, oz = origin_enu_m
    return x - ox, y - oy, z - oz


def swarm_from_local_xyz(x: float, y: float, z: float, origin_enu_m) -> tuple[float, float, float]:
    """Inverse of local_from_swarm_xyz: a vehicle's local ENU position in the swarm frame."""
    ox, oy, oz = origin_enu_m
    return x + ox, y + oy, z + oz


def local_origin_enu(lat_deg: float, lon_deg: float, alt_m: float, swarm_origin) -> tuple[float, float, float]:
    """Where a vehicle's local origin (PX4's EKF origin: GPS_GLOBAL_ORIGIN, geodetic) sits in the
    swarm's ENU frame, whose own geodetic origin is ``swarm_origin`` (lat_deg, lon_deg, alt_m
    attributes: the scenario's). The same origin gives exactly (0, 0, 0)."""
    o = swarm_origin
    return tuple(float(v) for v in enu_from_geodetic(lat_deg, lon_deg, alt_m, o.lat_deg, o.lon_deg, o.alt_m))
