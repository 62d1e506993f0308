"""Section IV end to end in the reference simulator: settling, attitude, bounds and the step-size check."""
from __future__ import annotations

import math

import numpy as np
import pytest

from bridge.cli.simulate import simulate


@pytest.fixture(scope="module")
def ideal():
    return simulate("paper", profile="ideal")


@pytest.fixture(scope="module")
def realistic():
    return simulate("paper", profile="realistic", with_bounds=False)


def _all(d):
    return [v for vals in d.values() for v in vals]


def test_ideal_observer_errors_settle_within_0_6_s(ideal):
    _, summary = ideal
    times = _all(summary["observer_settling_s"])
    assert all(t is not None and t < 0.6 for t in times), summary["observer_settling_s"]


def test_ideal_formation_settles_within_9_5_s_with_final_error_below_1mm(ideal):
    _, summary = ideal
    for label, vals in summary["formation_settling_s"].items():
        assert all(t is not None and t < 9.5 for t in vals[:3]), (label, vals)
    assert max(summary["final_position_error_m"].values()) < 1e-3


@pytest.mark.parametrize("which", ["ideal", "realistic"])
def test_attitude_errors_stay_calm_once_the_formation_has_formed(which, ideal, realistic):
    """No limit cycle in the cascade: after 10 s every attitude error is below 2e-3 rad."""
    record = (ideal if which == "ideal" else realistic)[0]
    late = record.t_s > 10.0
    assert np.abs(record.attitude_error_rad[late]).max() < 2e-3


def test_observer_bound_is_never_below_the_measured_settling_time(ideal):
    _, summary = ideal
    bounds = summary["bounds"]["observer_axis_s"]
    for label, vals in summary["observer_settling_s"].items():
        for measured, bound in zip(vals, bounds[label]):
            assert measured <= bound, (label, measured, bound)


def test_lyapunov_constants_of_33_and_43_are_reported_not_positive(ideal):
    b = ideal[1]["bounds"]
    assert not b["position_c1_positive"] and b["position_s"] is None
    assert not b["attitude_c2_positive"] and b["attitude_s"] is None
    assert b["position_estimate_s"] is not None and "not a bound" in b["position_estimate_basis"]


def test_realistic_profile_forms_within_9_5_s_inside_its_limits(realistic):
    record, summary = realistic
    for label, vals in summary["formation_settling_s"].items():
        assert all(t is not None and t < 9.5 for t in vals[:3]), (label, vals)
    t_max = summary["limits"]["thrust_max_n"]
    assert math.isclose(t_max, 2.5 * 1.0 * 9.8)
    assert max(summary["max_thrust_n"].values()) <= t_max + 1e-9
    assert max(summary["max_tilt_rad"].values()) <= math.radians(35.0) + 0.02  # tracking overshoot of the inner loop
    assert np.all(record.thrust_n >= 0.0)
    assert max(summary["saturated_s"].values()) > 0.0  # the limits really bind on this scenario


def test_settling_times_change_by_under_2_percent_when_the_steps_are_halved():
    """Formation errors: both steps halved. Observer errors: the inner (integration) step halved;
    the outer step is also the exchange period of the distributed observer, which is part of
    its dynamics (see benchmarks/bench_outer_rate.py), not an integration error."""
    _, base = simulate("paper", duration_s=10.0, with_bounds=False)
    _, both = simulate("paper", duration_s=10.0, outer_rate_hz=1000.0, inner_rate_hz=2000.0, with_bounds=False)
    _, inner = simulate("paper", duration_s=2.0, inner_rate_hz=2000.0, with_bounds=False)
    for label in base["formation_settling_s"]:
        for a, b in zip(base["formation_settling_s"][label][:3], both["formation_settling_s"][label][:3]):
            assert abs(a - b) <= 0.02 * a, (label, a, b)
        for a, b in zip(base["observer_settling_s"][label], inner["observer_settling_s"][label]):
            assert abs(a - b) <= 0.02 * a, (label, a, b)


def test_plots_are_written(tmp_path):
    from bridge.runs.plots import write_plots
    record, _ = simulate("paper", duration_s=0.5, with_bounds=False)
    paths = write_plots(record, tmp_path)
    assert {p.name for p in paths} >= {"fig3_trajectories.png", "fig4_observer_errors.png",
                                        "fig5_position_errors.png", "fig6_attitude_errors.png", "thrust_tilt.png"}
    assert all(p.stat().st_size > 10_000 for p in paths)


# --- The pipelined exchange of the observer's rates (agents/observer.py) --------------------

def _rate_error_after(record, t0_s: float) -> float:
    """max |xhat_i' - v0| after t0: the rate each follower integrated at each step (its estimate's
    step difference) against the leader's velocity at that step."""
    dt = record.t_s[1] - record.t_s[0]
    rates = np.diff(record.p_est_m, axis=0) / dt
    k0 = int(round(t0_s / dt))
    return float(np.abs(rates[k0:] - record.leader_v_mps[k0:-1, None, :]).max())


@pytest.mark.parametrize("outer_hz", [50.0, 100.0])
def test_pipelined_exchange_settles_the_observer_within_0_6_s_at_low_outer_rates(outer_hz):
    record, summary = simulate("paper", profile="ideal", outer_rate_hz=outer_hz, exchange="pipelined",
                               duration_s=12.0, with_bounds=False)
    assert max(_all(summary["observer_settling_s"])) < 0.6
    assert all(max(v[:3]) < 9.5 for v in summary["formation_settling_s"].values())
    assert max(summary["final_position_error_m"].values()) < 1e-3
    # Once settled, the rate it integrates is the leader's velocity's mean over the step, which
    # differs from v0 at the step's start by dt |a0| / 2 (|a0| = 0.2 m/s^2 on the helix); the
    # one-sweep exchange at the same rate is far off (a limit cycle), and slow.
    assert _rate_error_after(record, 1.5) < 1.1 * 0.2 / outer_hz / 2
    jacobi, jacobi_summary = simulate("paper", profile="ideal", outer_rate_hz=outer_hz, duration_s=3.0,
                                      with_bounds=False)
    assert max(_all(jacobi_summary["observer_settling_s"])) > 0.9
    assert _rate_error_after(jacobi, 1.5) > 10 * _rate_error_after(record, 1.5)
