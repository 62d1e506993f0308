"""Frame conversions of bridge/frames.py: paper frames (ENU/FLU, (1)) against the wire (NED/FRD).

Every property is checked against an independent construction in this file (elementary
rotations, a ZYX decomposition, a finite-difference angular rate), never against the
module's own inverse alone.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from agents import frames

ANGLE = st.floats(-math.pi, math.pi, allow_nan=False)
PITCH = st.floats(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3, allow_nan=False)
WIDE_ANGLE = st.floats(-4 * math.pi, 4 * math.pi, allow_nan=False)
RATE = st.floats(-10.0, 10.0, allow_nan=False)
COMP = st.floats(-1e3, 1e3, allow_nan=False)
QCOMP = st.floats(-1.0, 1.0, allow_nan=False)

# Rotations that are far from trivial: every angle away from 0 by at least 0.1 rad.
NONTRIVIAL = st.floats(0.1, math.pi - 0.1).flatmap(lambda a: st.sampled_from([a, -a]))

quaternions = st.tuples(QCOMP, QCOMP, QCOMP, QCOMP).map(np.array).filter(lambda q: np.linalg.norm(q) > 1e-2)
paper_triples = st.tuples(PITCH, ANGLE, ANGLE).map(np.array)


def rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def zyx_decomposition(r):
    """(roll about x, pitch about y, yaw about z) of r = Rz(yaw) Ry(pitch) Rx(roll)."""
    pitch = math.asin(max(-1.0, min(1.0, -r[2, 0])))
    yaw = math.atan2(r[1, 0], r[0, 0])
    roll = math.atan2(r[2, 1], r[2, 2])
    return roll, pitch, yaw


def angle_diff(a, b):
    """a - b wrapped to (-pi, pi], elementwise."""
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    return np.angle(np.exp(1j * d))


def assert_same_angles(a, b, tol=1e-9):
    np.testing.assert_allclose(angle_diff(a, b), 0.0, atol=tol)


def assert_rotation(r):
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)


# --- rotation (1) and the quaternion ------------------------------------------------------

@given(paper_triples)
def test_rotation_from_euler_is_transpose_of_paper_eq1_and_zyx(att):
    th, ps, ph = att
    ct, st_, cp, sp, cf, sf = (math.cos(th), math.sin(th), math.cos(ps), math.sin(ps),
                               math.cos(ph), math.sin(ph))
    r_i_to_b = np.array([  # (1), typed from the paper
        [ct * cp, ct * sp, -st_],
        [sf * st_ * cp - cf * sp, sf * st_ * sp + cf * cp, sf * ct],
        [cf * st_ * cp + sf * sp, cf * st_ * sp - sf * cp, cf * ct],
    ])
    r = frames.rotation_from_euler(att)
    np.testing.assert_allclose(r, r_i_to_b.T, atol=1e-15)
    np.testing.assert_allclose(r, rz(ps) @ ry(th) @ rx(ph), atol=1e-14)
    assert_rotation(r)


@given(paper_triples)
def test_thrust_axis_of_rotation_is_eq18_direction(att):
    th, ps, ph = att
    expected = np.array([math.cos(ps) * math.sin(th) * math.cos(ph) + math.sin(ps) * math.sin(ph),
                         math.sin(ps) * math.sin(th) * math.cos(ph) - math.cos(ps) * math.sin(ph),
                         math.cos(th) * math.cos(ph)])
    np.testing.assert_allclose(frames.rotation_from_euler(att) @ [0.0, 0.0, 1.0], expected, atol=1e-15)


@given(quaternions)
def test_quaternion_to_rotation_to_quaternion_round_trip(q):
    qn = q / np.linalg.norm(q)
    r = frames.rotation_from_quaternion(q)
    assert_rotation(r)
    back = frames.quaternion_from_rotation(r)
    assert back[0] >= 0.0
    assert np.linalg.norm(back) == pytest.approx(1.0, abs=1e-12)
    # Same unit quaternion up to the sign ambiguity.
    assert min(np.linalg.norm(back - qn), np.linalg.norm(back + qn)) < 1e-9


@given(quaternions)
def test_rotation_from_quaternion_rotates_vectors_like_quaternion_product(q):
    qn = q / np.linalg.norm(q)
    w, u = qn[0], qn[1:]
    v = np.array([0.3, -1.2, 2.0])
    # v' = q v q* written out: v + 2w (u x v) + 2 u x (u x v)
    expected = v + 2.0 * w * np.cross(u, v) + 2.0 * np.cross(u, np.cross(u, v))
    np.testing.assert_allclose(frames.rotation_from_quaternion(q) @ v, expected, atol=1e-12)


@given(paper_triples)
def test_rotation_to_quaternion_to_rotation_round_trip(att):
    r = frames.rotation_from_euler(att)
    q = frames.quaternion_from_rotation(r)
    np.testing.assert_allclose(frames.rotation_from_quaternion(q), r, atol=1e-12)


@pytest.mark.parametrize("axis_angle", [(0, math.pi), (1, math.pi), (2, math.pi), (2, math.pi - 1e-9)])
def test_quaternion_from_rotation_of_half_turns(axis_angle):
    """Traces near -1 take the other branches of Shepperd's method."""
    axis, angle = axis_angle
    r = (rx, ry, rz)[axis](angle)
    q = frames.quaternion_from_rotation(r)
    np.testing.assert_allclose(frames.rotation_from_quaternion(q), r, atol=1e-12)


@given(quaternions)
def test_antipodal_quaternions_give_the_same_rotation(q):
    np.testing.assert_allclose(frames.rotation_from_quaternion(q), frames.rotation_from_quaternion(-q),
                               atol=1e-15)
    np.testing.assert_allclose(frames.euler_from_quaternion_ned_frd(q),
                               frames.euler_from_quaternion_ned_frd(-q), atol=1e-12)


@pytest.mark.parametrize("q", [
    (0.0, 0.0, 0.0, 0.0),
    (1e-9, 0.0, 0.0, 0.0),
    (math.nan, 0.0, 0.0, 1.0),
    (1.0, math.nan, 0.0, 0.0),
    (math.inf, 0.0, 0.0, 0.0),
    (1.0, 0.0, 0.0),
])
def test_degenerate_quaternion_raises_value_error(q):
    with pytest.raises(ValueError):
        frames.rotation_from_quaternion(q)
    with pytest.raises(ValueError):
        frames.euler_from_quaternion_ned_frd(q)


# --- paper triple <-> wire quaternion ----------------------------------------------------

@given(paper_triples)
def test_paper_triple_through_wire_quaternion_round_trip(att):
    q = frames.quaternion_ned_frd_from_euler(att)
    assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-12)
    back = frames.euler_from_quaternion_ned_frd(q)
    assert abs(back[0] - att[0]) < 1e-6  # pitch is not periodic inside (-pi/2, pi/2)
    assert_same_angles(back, att, tol=1e-6)
    # With the previous value as reference the triple comes back as it was (no wrap).
    np.testing.assert_allclose(frames.euler_from_quaternion_ned_frd(q, att), att, atol=1e-6)


@given(PITCH, NONTRIVIAL, NONTRIVIAL)
def test_combined_roll_pitch_yaw_round_trip_with_nonzero_yaw(theta, psi, phi):
    assume(abs(theta) > 0.05)
    att = np.array([theta, psi, phi])
    back = frames.euler_from_quaternion_ned_frd(frames.quaternion_ned_frd_from_euler(att))
    assert_same_angles(back, att, tol=1e-6)


@given(paper_triples)
def test_wire_quaternion_is_ned_frd_rotation_of_paper_attitude(att):
    """v_ned = R(q) v_frd must equal ENU->NED of R_B->I of FRD->FLU of v_frd."""
    q = frames.quaternion_ned_frd_from_euler(att)
    r_wire = frames.rotation_from_quaternion(q)
    enu_to_ned = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    frd_to_flu = np.diag([1.0, -1.0, -1.0])
    for v_frd in np.eye(3):
        expected = enu_to_ned @ (frames.rotation_from_euler(att) @ (frd_to_flu @ v_frd))
        np.testing.assert_allclose(r_wire @ v_frd, expected, atol=1e-12)


@given(paper_triples)
def test_euler_ned_from_paper_matches_zyx_of_ned_frd_rotation(att):
    r_ned_frd = frames.rotation_ned_frd_from_enu_flu(frames.rotation_from_euler(att))
    assert_rotation(r_ned_frd)
    roll, pitch, yaw = zyx_decomposition(r_ned_frd)
    got = frames.euler_ned_from_paper(att)
    assert_same_angles(got, (roll, pitch, yaw), tol=1e-9)
    # The documented mapping itself: roll_frd = phi, pitch_frd = -theta, yaw_ned = pi/2 - psi.
    theta, psi, phi = att
    assert_same_angles(got, (phi, -theta, math.pi / 2 - psi), tol=1e-12)
    assert all(-math.pi <= a < math.pi for a in got)


@given(paper_triples)
def test_euler_paper_from_ned_inverts_euler_ned_from_paper(att):
    back = frames.euler_paper_from_ned(*frames.euler_ned_from_paper(att))
    assert_same_angles(back, att, tol=1e-12)


def test_level_east_facing_paper_attitude_is_yaw_90_on_the_wire():
    """psi = 0 (nose East) is yaw_NED = 90 deg: q = (cos 45, 0, 0, sin 45)."""
    q = frames.quaternion_ned_frd_from_euler([0.0, 0.0, 0.0])
    np.testing.assert_allclose(q, [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)], atol=1e-12)
    q_north = frames.quaternion_ned_frd_from_euler([0.0, math.pi / 2, 0.0])
    np.testing.assert_allclose(q_north, [1.0, 0.0, 0.0, 0.0], atol=1e-12)


def test_positive_paper_pitch_is_nose_down_and_negative_frd_pitch():
    """theta > 0 tilts the thrust toward +x (East): the nose goes down, pitch_FRD < 0."""
    att = [0.3, 0.0, 0.0]
    nose_enu = frames.rotation_from_euler(att) @ [1.0, 0.0, 0.0]
    assert nose_enu[2] < 0.0
    roll, pitch, yaw = frames.euler_ned_from_paper(att)
    assert pitch == pytest.approx(-0.3)
    nose_ned = frames.rotation_from_quaternion(frames.quaternion_ned_frd_from_euler(att)) @ [1.0, 0.0, 0.0]
    assert nose_ned[2] > 0.0  # D positive: below the horizon


@given(st.tuples(ANGLE, ANGLE, ANGLE).map(np.array))
def test_ned_frd_and_enu_flu_rotation_conversions_are_inverse(att):
    r = frames.rotation_from_euler(att)
    np.testing.assert_allclose(frames.rotation_enu_flu_from_ned_frd(frames.rotation_ned_frd_from_enu_flu(r)), r,
                               atol=1e-15)


# --- vectors -----------------------------------------------------------------------------

@given(st.tuples(COMP, COMP, COMP).map(np.array))
def test_enu_to_ned_vector_is_y_x_minus_z_and_round_trips(v):
    x, y, z = v
    ned = frames.vector_ned_from_enu(v)
    np.testing.assert_array_equal(ned, [y, x, -z])
    np.testing.assert_array_equal(frames.vector_enu_from_ned(ned), v)


@given(st.tuples(COMP, COMP, COMP).map(np.array))
def test_flu_to_frd_body_vector_round_trips(w):
    frd = frames.rates_frd_from_flu(w)
    np.testing.assert_array_equal(frd, [w[0], -w[1], -w[2]])
    np.testing.assert_array_equal(frames.rates_flu_from_frd(frd), w)


# --- angular rates -----------------------------------------------------------------------

@given(st.tuples(st.floats(-1.4, 1.4), ANGLE, ANGLE).map(np.array), st.tuples(RATE, RATE, RATE).map(np.array))
def test_body_rates_and_euler_rates_round_trip_away_from_pitch_90(att, rates):
    w = frames.body_rates_flu_from_euler_rates(att, rates)
    np.testing.assert_allclose(frames.euler_rates_from_body_rates_flu(att, w), rates, atol=1e-9)
    back = frames.body_rates_flu_from_euler_rates(att, frames.euler_rates_from_body_rates_flu(att, w))
    np.testing.assert_allclose(back, w, atol=1e-9)


@settings(max_examples=50)
@given(st.tuples(st.floats(-1.4, 1.4), ANGLE, ANGLE).map(np.array), st.tuples(RATE, RATE, RATE).map(np.array))
def test_body_rates_are_the_angular_velocity_of_the_rotation(att, rates):
    """[w]x = R^T R' with R' by a central difference of rotation_from_euler along the rates."""
    h = 1e-6
    r = frames.rotation_from_euler(att)
    r_dot = (frames.rotation_from_euler(att + h * rates) - frames.rotation_from_euler(att - h * rates)) / (2 * h)
    skew = r.T @ r_dot
    w_fd = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
    np.testing.assert_allclose(frames.body_rates_flu_from_euler_rates(att, rates), w_fd, atol=1e-6)


def test_euler_rates_at_pitch_90_raise():
    with pytest.raises(ValueError):
        frames.euler_rates_from_body_rates_flu([math.pi / 2, 0.0, 0.0], [0.1, 0.2, 0.3])


# --- branches ----------------------------------------------------------------------------

@given(st.tuples(WIDE_ANGLE, WIDE_ANGLE, WIDE_ANGLE).map(np.array),
       st.tuples(WIDE_ANGLE, WIDE_ANGLE, WIDE_ANGLE).map(np.array))
def test_nearest_euler_keeps_the_rotation_and_stays_within_pi_of_reference(att, ref):
    out = frames.nearest_euler(att, ref)
    np.testing.assert_allclose(frames.rotation_from_euler(out), frames.rotation_from_euler(att), atol=1e-9)
    assert np.all(np.abs(out - ref) <= math.pi + 1e-9)


@given(paper_triples, st.tuples(st.floats(-1e-3, 1e-3), st.floats(-1e-3, 1e-3), st.floats(-1e-3, 1e-3)),
       st.integers(-2, 2))
def test_nearest_euler_follows_a_reference_near_the_other_branch(att, delta, turns):
    """The reference near (pi - theta, psi + pi, phi + pi) + 2 pi k gets that triple back."""
    other = np.array([math.pi - att[0], att[1] + math.pi, att[2] + math.pi]) + 2 * math.pi * turns
    ref = other + np.array(delta)
    np.testing.assert_allclose(frames.nearest_euler(att, ref), other, atol=1e-9)


def test_nearest_euler_keeps_pitch_continuous_through_90_degrees():
    """A pitch setpoint sweeping 80 -> 100 deg decodes continuously when each value is the next reference."""
    ref = np.array([math.radians(80.0), 0.4, -0.2])
    for deg in np.linspace(80.0, 100.0, 41):
        att = np.array([math.radians(deg), 0.4, -0.2])
        q = frames.quaternion_ned_frd_from_euler(att)
        out = frames.euler_from_quaternion_ned_frd(q, ref)
        assert abs(out[0] - ref[0]) < math.radians(1.0)
        ref = out
    assert ref[0] == pytest.approx(math.radians(100.0), abs=1e-6)
