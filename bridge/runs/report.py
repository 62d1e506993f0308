"""From a run's time series to the paper's tables: settling times, bounds, saturation.

``summarize`` returns a plain dict (the ``--json`` object); ``format_report`` renders
Tables 5 and 6 with the paper's values beside ours. Shared by ``formation simulate`` and
(later) ``formation run``/``report``, which build the same record from the agents' logs.
"""
from __future__ import annotations

import math

import numpy as np

from agents import bounds
from sim.scenario import Scenario

# Section IV, Tables 5 and 6 (seconds).
PAPER_TABLE5 = {1: (0.185, 0.539, 0.194), 2: (0.189, 0.543, 0.198), 3: (0.189, 0.543, 0.198)}
PAPER_TABLE6 = {1: (8.456, 9.005, 8.352, 0.0, 3.981, 0.0), 2: (8.651, 8.902, 8.507, 0.0, 3.474, 0.0),
                3: (8.618, 9.013, 8.960, 4.395, 3.981, 4.212)}
TABLE5_COLUMNS = ("x0-x^", "y0-y^", "z0-z^")
TABLE6_COLUMNS = ("e_x", "e_y", "e_z", "e_theta", "e_psi", "e_phi")
# Under sensor noise the formation error cannot settle below the noise: the settling band is
# then this many standard deviations of the position noise (sim/sensors.py), if that is wider
# than the scenario's tolerance.
NOISE_BAND_SIGMAS = 3.0
STEADY_MIN_FRACTION = 0.25  # the steady window is at least the last quarter of the run


def settling_band_m(s: Scenario) -> tuple[float, str]:
    """The band the formation's settling is measured against, and why: the tolerance, or
    NOISE_BAND_SIGMAS x the position noise (white and random-walk bias at the end of the run)."""
    level = s.position_noise_level_m()
    band = NOISE_BAND_SIGMAS * level
    if band <= s.tolerance_m:
        return s.tolerance_m, "tolerance_m"
    return band, (f"{NOISE_BAND_SIGMAS:g} x the position noise ({level:.4g} m per axis): the formation error "
                  f"cannot settle inside tolerance_m = {s.tolerance_m:g} m under it")


def steady_window_start_s(t_s: np.ndarray, settled_s: float) -> float:
    """Where the steady state is taken from: the last STEADY_MIN_FRACTION of the run, or from
    the settling time if the error settles later than that; the last STEADY_MIN_FRACTION too if
    it never settles (then the band is the error's own)."""
    last = float(t_s[0] + (1.0 - STEADY_MIN_FRACTION) * (t_s[-1] - t_s[0]))
    return max(settled_s, last) if math.isfinite(settled_s) else last


def settling_time(t_s: np.ndarray, error: np.ndarray, tolerance: float) -> float:
    """The settling band of docs/design/departures.md (item 7): the last time |error| exceeds the tolerance (0 if never; inf if it
    is still above at the end of the run)."""
    above = np.nonzero(~(np.abs(error) <= tolerance))[0]  # NaN (no estimate: a silent agent) counts as above
    if above.size == 0:
        return 0.0
    last = int(above[-1])
    return math.inf if last == len(t_s) - 1 else float(t_s[last + 1])


def _json_float(x) -> float | None:
    """A float for JSON, None for NaN (no data) or inf."""
    x = float(x)
    return x if math.isfinite(x) else None


def _json_number(x: float):
    return None if not math.isfinite(x) else round(float(x), 6)


def observer_bound_s(s: Scenario) -> np.ndarray:
    """Bound (15) on each follower's observer settling time, per axis, (N, 3) s, from the
    scenario's initial estimates (agents/bounds.py)."""
    est0 = np.array([f.observer_p0_m for f in s.followers])
    p0 = s.leader.initial.p_enu_m
    return np.array([bounds.observer_bounds_s(s.graph, est0[:, a], p0[a], s.observer.eta[a], s.observer.alpha[a])
                     for a in range(3)]).T


def compute_bounds(s: Scenario, record, rng: np.random.Generator) -> dict:
    """Bounds (15), (33), (43) for the scenario's initial conditions (see agents/bounds.py)."""
    labels = [f.label for f in s.followers]
    per_axis = observer_bound_s(s)
    c1 = bounds.position_lyapunov_constant(s.graph, s.position.k1, s.position.k2, s.position.alpha1, rng)
    c2 = bounds.attitude_lyapunov_constant(s.attitude.k3, s.attitude.k4, s.attitude.alpha3, rng)
    # Estimates (not bounds): the nominal error systems (23) and (40) from the initial errors.
    ex0 = np.array([f.observer_p0_m - f.initial.p_enu_m + f.offset_m for f in s.followers])
    ev0 = np.array([f.observer_v0_mps - f.initial.v_enu_mps for f in s.followers])
    rhs23 = bounds.position_error_rhs(s.graph, s.position.k1, s.position.k2, s.position.alpha1)
    n = len(labels)
    x23 = np.stack([np.concatenate([ex0[:, a], ev0[:, a]]) for a in range(3)])  # the three axes, one batch
    t23 = float(bounds.nominal_settling_time(rhs23, x23, n, s.tolerance_m, horizon_s=max(s.duration_s, 20.0),
                                             dt_s=2e-3).max())
    e_att0 = (record.att_d_rad[0] - record.att_rad[0] + np.pi) % (2 * np.pi) - np.pi
    rhs40 = bounds.attitude_error_rhs(s.attitude.k3, s.attitude.k4, s.attitude.alpha3)
    x40 = np.stack([e_att0.ravel(), np.zeros(e_att0.size)], axis=-1)  # every initial attitude error, one batch
    t40 = float(bounds.nominal_settling_time(rhs40, x40, 1, s.tolerance_rad, horizon_s=20.0, dt_s=2e-3).max())
    basis = ("estimate, not a bound: the error system integrated from the initial errors, with "
             "continuous exchange and exact inner loops")
    return {
        "observer_s": {str(l): _json_number(per_axis[i].max()) for i, l in enumerate(labels)},
        "observer_axis_s": {str(l): [_json_number(v) for v in per_axis[i]] for i, l in enumerate(labels)},
        "position_c1": c1.c, "position_c1_positive": c1.positive,
        "position_s": None,  # (33) needs c1 > 0
        "position_estimate_s": _json_number(t23), "position_estimate_basis": basis + " (23)",
        "attitude_c2": c2.c, "attitude_c2_positive": c2.positive,
        "attitude_s": None,
        "attitude_estimate_s": _json_number(t40), "attitude_estimate_basis": basis + " (40)",
    }


def summarize(record, wall_s: float, rng: np.random.Generator | None = None, with_bounds: bool = True) -> dict:
    s = record.scenario
    t = record.t_s
    labels = record.labels
    obs = record.observer_error_m
    form = record.formation_error_m
    att = record.attitude_error_rad
    tilt = np.arccos(np.clip(np.cos(record.att_rad[..., 0]) * np.cos(record.att_rad[..., 2]), -1, 1))
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    out = {
        "scenario": s.name, "profile": s.profile_name,
        "outer_rate_hz": s.outer_rate_hz, "inner_rate_hz": s.inner_rate_hz,
        "tolerance_m": s.tolerance_m, "tolerance_rad": s.tolerance_rad,
        "observer_settling_s": {}, "formation_settling_s": {}, "final_position_error_m": {},
        "max_thrust_n": {}, "max_tilt_rad": {}, "saturated_s": {},
        "sim_s": float(t[-1]), "wall_s": float(wall_s),
    }
    band, basis = settling_band_m(s)
    out.update({"settling_band_m": band, "settling_band_basis": basis, "formation_band_settling_s": {},
                "steady_from_s": {}, "steady_rms_m": {}, "steady_max_m": {},
                "disturbance": s.disturbance_summary()})
    form_norm = np.linalg.norm(form, axis=-1)  # (K, N)
    for i, l in enumerate(labels):
        key = str(l)
        out["observer_settling_s"][key] = [_json_number(settling_time(t, obs[:, i, a], s.tolerance_m)) for a in range(3)]
        out["formation_settling_s"][key] = (
            [_json_number(settling_time(t, form[:, i, a], s.tolerance_m)) for a in range(3)]
            + [_json_number(settling_time(t, att[:, i, a], s.tolerance_rad)) for a in range(3)])
        final = float(np.linalg.norm(form[-1, i]))
        out["final_position_error_m"][key] = final if math.isfinite(final) else None  # None: no data at the end
        out["max_thrust_n"][key] = float(np.nanmax(record.thrust_n[:, i])) if np.isfinite(record.thrust_n[:, i]).any() \
            else None
        out["max_tilt_rad"][key] = float(np.nanmax(tilt[:, i])) if np.isfinite(tilt[:, i]).any() else None
        out["saturated_s"][key] = float(record.saturated[:, i].sum() * dt)
        # The robustness study's view: settling into the (noise-aware) band, then the steady band.
        band_s = [settling_time(t, form[:, i, a], band) for a in range(3)]
        out["formation_band_settling_s"][key] = [_json_number(v) for v in band_s]
        t0 = steady_window_start_s(t, max(band_s))
        steady = form_norm[t >= t0 - 1e-9, i]
        steady = steady[np.isfinite(steady)]  # a series that ends a step early (a run stopped mid-way) is NaN there
        out["steady_from_s"][key] = t0
        # None where there is no data (a follower whose agent died and was not restarted)
        out["steady_rms_m"][key] = _json_float(np.sqrt(np.mean(steady ** 2))) if steady.size else None
        out["steady_max_m"][key] = _json_float(steady.max()) if steady.size else None
    prof = s.profile
    nominal = s.followers[0].nominal_params  # the limits are the laws', for the mass they believe in
    out["limits"] = {
        "thrust_max_n": _json_number(prof.thrust_max_n(nominal.mass_kg, nominal.gravity_mps2)),
        "tilt_max_rad": _json_number(prof.tilt_max_rad) if prof.tilt_max_rad < math.pi else None,
    }
    extra = record.extra
    # What a degraded run adds (bridge/runs/run_dir.py ``fault_summary`` for the swarm); the reference
    # simulator has no autopilot, so no failsafe, and no process.
    out["failsafe_s"] = {str(l): None for l in labels}
    out["neighbour_changes"] = {str(l): extra.get("neighbour_changes", {}).get(str(l), 0) for l in labels}
    out["messages_lost"] = {str(l): extra.get("messages_lost", {}).get(str(l), 0) for l in labels}
    out["processes_left"] = 0
    if with_bounds:
        out["bounds"] = compute_bounds(s, record, rng or np.random.default_rng(0))
    return out


def _fmt(x) -> str:
    return "  never" if x is None else f"{x:7.3f}"


def _disturbance_lines(d: dict | None) -> list[str]:
    """One line on what differs from the controllers' model (nothing: one line saying so)."""
    if not d:
        return []
    parts = []
    if d["wind_speed_mps"] > 0.0 or d["turbulence"] != "none":
        parts.append(f"wind {d['wind_speed_mps']:.3g} m/s {tuple(round(c, 3) for c in d['wind_mean_enu_mps'])}, "
                     f"turbulence {d['turbulence']}")
    for key, v in d["vehicles"].items():
        own = []
        if v["truth_differs_from_model"]:
            own.append(f"mass x{v['mass_ratio']:.3g}" if v["mass_ratio"] != 1.0 else "parameters mismatched")
        if v["thrust_constant_ratio"] != 1.0:
            own.append(f"thrust constant x{v['thrust_constant_ratio']:.3g}")
        if v["thrust_lag_s"] > 0.0:
            own.append(f"rotor lag {v['thrust_lag_s'] * 1e3:.3g} ms")
        if v["drag_quadratic_kgpm"] > 0.0:
            own.append(f"quadratic drag {v['drag_quadratic_kgpm']:.3g} kg/m")
        noise = {k: x for k, x in v["sensor"].items() if x > 0.0}
        if noise:
            own.append("sensor " + ", ".join(f"{k} {x:.3g}" for k, x in noise.items()))
        if own:
            parts.append(f"vehicle {key}: " + ", ".join(own))
    if not parts:
        return ["  the plant is the controllers' model, with perfect state feedback"]
    return [f"  seed {d['seed']}; " + "; ".join(parts)]


def format_report(summary: dict) -> str:
    lines = [f"scenario {summary['scenario']}, profile {summary['profile']}, outer {summary['outer_rate_hz']:g} Hz, "
             f"inner {summary['inner_rate_hz']:g} Hz, tolerance {summary['tolerance_m']} m / {summary['tolerance_rad']} rad",
             "", "Table 5: observer settling time, s (ours | paper)  [bound (15)]"]
    lines.append("  label " + "".join(f"{c:>18}" for c in TABLE5_COLUMNS) + "     bound")
    b = summary.get("bounds", {})
    for key, vals in summary["observer_settling_s"].items():
        paper = PAPER_TABLE5.get(int(key), (None,) * 3)
        cells = "".join(f"  {_fmt(v)} |{_fmt(p)}" for v, p in zip(vals, paper))
        bound = _fmt(b["observer_s"].get(key)) if b else "      -"
        lines.append(f"  {key:>5} {cells}   {bound}")
    lines += ["", "Table 6: formation settling time, s (ours | paper)"]
    lines.append("  label " + "".join(f"{c:>18}" for c in TABLE6_COLUMNS))
    for key, vals in summary["formation_settling_s"].items():
        paper = PAPER_TABLE6.get(int(key), (None,) * 6)
        lines.append(f"  {key:>5} " + "".join(f"  {_fmt(v)} |{_fmt(p)}" for v, p in zip(vals, paper)))
    if b:
        lines += ["", "Bounds"]
        obs_ok = all(b["observer_s"][k] is not None and all(v is not None and v <= b["observer_s"][k] + 1e-9 for v in vals)
                     for k, vals in summary["observer_settling_s"].items())
        lines.append(f"  observer (15): {', '.join(f'{k}: {v:.3f} s' for k, v in b['observer_s'].items())}"
                     f"  -> measured {'within' if obs_ok else 'NOT within'} the bound")
        for name, eq, c, ok, est, basis in (("position", "(33)", b["position_c1"], b["position_c1_positive"],
                                             b["position_estimate_s"], b["position_estimate_basis"]),
                                            ("attitude", "(43)", b["attitude_c2"], b["attitude_c2_positive"],
                                             b["attitude_estimate_s"], b["attitude_estimate_basis"])):
            if ok:
                lines.append(f"  {name} {eq}: c = {c:.4g}")
            else:
                lines.append(f"  {name} {eq}: no bound. The constant c is not positive (largest V' on the unit level "
                             f"set = {abs(c):.3g}: V' vanishes wherever the velocity error does), so {eq} does not hold.")
            lines.append(f"      {_fmt(est).strip()} s = {basis}")
    if "steady_rms_m" in summary:
        lines += ["", "Formation error after settling (robustness)"]
        lines += _disturbance_lines(summary.get("disturbance"))
        band = summary["settling_band_m"]
        if summary["settling_band_basis"] != "tolerance_m":
            lines.append(f"  under sensor noise the error never stays inside {summary['tolerance_m']:g} m (the 'never' "
                         f"above): settling against a {band:.3g} m band, {summary['settling_band_basis']}")
        for key, vals in summary["formation_band_settling_s"].items():
            settle = max((v for v in vals), key=lambda v: math.inf if v is None else v)
            frm, rms, mx = (summary[k][key] for k in ("steady_from_s", "steady_rms_m", "steady_max_m"))
            steady = "no steady part (the run ended first)" if frm is None or rms is None or mx is None else \
                f"from {frm:.2f} s: |e| RMS {rms:.3e} m, max {mx:.3e} m"
            lines.append(f"  {key:>5}: inside {band:.3g} m from {_fmt(settle).strip()} s (x y z:"
                         f"{''.join(_fmt(v) for v in vals)}); {steady}")
    lines += ["", "Saturation and limits"]
    lim = summary["limits"]
    lines.append(f"  limits: thrust {('%.2f N' % lim['thrust_max_n']) if lim['thrust_max_n'] is not None else 'none'}, "
                 f"tilt {('%.3f rad' % lim['tilt_max_rad']) if lim['tilt_max_rad'] is not None else 'none'}")
    for key in summary["max_thrust_n"]:
        thrust = summary['max_thrust_n'][key]
        lines.append(f"  {key:>5}: max thrust {thrust if thrust is not None else math.nan:8.2f} N, max tilt "
                     f"{summary['max_tilt_rad'][key] or math.nan:6.3f} rad, saturated {summary['saturated_s'][key]:6.2f} s, "
                     f"final |e| {summary['final_position_error_m'][key] or math.nan:.2e} m")
    lines.append(f"\n  {summary['sim_s']:.2f} s simulated in {summary['wall_s']:.2f} s wall "
                 f"({summary['sim_s'] / max(summary['wall_s'], 1e-9):.1f}x real time)")
    return "\n".join(lines)
