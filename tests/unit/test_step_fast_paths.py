"""The per-step fast paths give exactly what the general code they stand in for gives.

Frame conversions on floats against the matrix products (bit for bit, signed zeros and
non-finite values included); the nearest-branch, quaternion and formation-error helpers against
their former array forms; VehicleState.of_vector against the validating constructor; a clean
network channel against the draws it skips; the CSV writers' %.17g against the floats written.
"""
from __future__ import annotations

import itertools
import math
import struct

import numpy as np
import pytest

from agents import frames as F
from agents.messages import FLAT_SIZE, M_P_EST, EstimateMessage
from agents.trust import formation_error_m
from bridge.runs.series import CSV_COLUMNS, TRUTH_COLUMNS, SeriesWriter, TruthWriter, read_series, read_truth
from sim.network import CLEAN_FATE, Channel, ChannelSpec, Fate, NetworkModel, Partition, StepInbox
from sim.vehicle import VehicleState

SPECIAL = [0.0, -0.0, 1.5, -2.25, 1e-300, -1e-300, 1e300, -1e300, math.inf, -math.inf, math.nan, 5e-324, 0.1]


def _bits(a) -> bytes:
    return np.asarray(a, dtype=float).tobytes()


def test_permutations_are_the_matrix_products_bit_for_bit():
    rng = np.random.default_rng(0)
    cases = list(itertools.product(SPECIAL, repeat=3)) + [tuple(v) for v in rng.normal(size=(2000, 3)) * 100]
    with np.errstate(invalid="ignore"):
        for x, y, z in cases:
            for v in ((x, y, z), np.array((x, y, z)), [x, y, z], (1, 2, 3)):
                ref_n, ref_f = F.ENU_TO_NED @ np.asarray(v, dtype=float), F.FLU_TO_FRD @ np.asarray(v, dtype=float)
                assert _bits(F.vector_ned_from_enu(v)) == _bits(ref_n)
                assert _bits(F.vector_enu_from_ned(v)) == _bits(ref_n)
                assert _bits(F.rates_frd_from_flu(v)) == _bits(ref_f)
                assert _bits(F.rates_flu_from_frd(v)) == _bits(ref_f)


def _nearest_by_wrap_pi(att, ref):
    """nearest_euler as it was written, with wrap_pi calls and arrays."""
    r0, r1, r2 = (float(a) for a in ref)
    th, ps, ph = (float(a) for a in att)
    w = F.wrap_pi
    a = (r0 + w(th - r0), r1 + w(ps - r1), r2 + w(ph - r2))
    b = (r0 + w(math.pi - th - r0), r1 + w(ps + math.pi - r1), r2 + w(ph + math.pi - r2))
    da = (a[0] - r0) ** 2 + (a[1] - r1) ** 2 + (a[2] - r2) ** 2
    db = (b[0] - r0) ** 2 + (b[1] - r1) ** 2 + (b[2] - r2) ** 2
    return np.array(a if da <= db else b)


def _quaternion_by_array(att):
    th, ps, ph = (float(a) for a in att)
    yaw, pitch, roll = math.pi / 2.0 - ps, -th, ph
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    q = np.array([cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                  cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])
    return -q if q[0] < 0.0 else q


def test_branch_and_quaternion_helpers_agree_with_their_array_forms():
    rng = np.random.default_rng(1)
    for _ in range(5000):
        att, ref = rng.uniform(-7, 7, 3), rng.uniform(-7, 7, 3)
        want = _nearest_by_wrap_pi(att, ref)
        assert _bits(F.nearest_euler(att, ref)) == _bits(want)
        assert _bits(F.nearest_euler_xyz(tuple(att.tolist()), list(ref))) == _bits(want)
        assert _bits(F.quaternion_ned_frd_from_euler(att)) == _bits(_quaternion_by_array(att))
        q = F.quaternion_ned_frd_from_euler(att)
        assert _bits(F.euler_from_quaternion_ned_frd(q, ref)) == _bits(F.euler_from_quaternion_ned_frd_xyz(q, ref))


def test_formation_error_is_the_predicted_one():
    rng = np.random.default_rng(2)
    for _ in range(3000):
        msg = EstimateMessage.from_flat(1, 3, float(rng.uniform(0, 10)), tuple((rng.normal(size=21) * 10).tolist()))
        off, t = rng.normal(size=3) * 3, float(rng.uniform(0, 12))
        p_est, _, p, _ = msg.predicted_xyz(t)
        want = math.sqrt(sum((p_est[a] - p[a] + off[a]) ** 2 for a in range(3)))
        assert formation_error_m(msg, off, t) == want
        assert formation_error_m(msg, tuple(off.tolist()), t) == want


def test_row_values_fill_the_inbox_as_the_row_does():
    msg = EstimateMessage.from_flat(2, 5, 0.02, tuple(float(i) / 7 for i in range(21)))
    a, b = np.zeros(22), np.zeros(22)
    a[:] = msg.row_values()
    b[:] = msg.row
    assert a.tobytes() == b.tobytes()
    assert msg.row_values() is msg.row  # once made, the row itself


def test_state_of_vector_is_the_validated_state():
    x = np.random.default_rng(3).normal(size=12)
    fast, slow = VehicleState.of_vector(x.copy()), VehicleState.from_array(x)
    for name in ("p_enu_m", "v_enu_mps", "att_rad", "att_rate_radps"):
        assert getattr(fast, name).tobytes() == getattr(slow, name).tobytes()
        assert not getattr(fast, name).flags.writeable
    bad = x.copy()
    bad[7] = math.nan
    with pytest.raises(ValueError, match="att_rad must be finite"):
        VehicleState.of_vector(bad)


def _drawn(spec, n):
    """The fates of a channel's generator as they were drawn before the shortcuts: five uniforms
    per message, one call each, every channel, clean or not."""
    rng = np.random.Generator(np.random.PCG64(np.random.SeedSequence([spec.seed, 1, 2])))
    leave = 1.0 / spec.burst if spec.burst > 1.0 and spec.loss > 0.0 else None
    enter = spec.loss * leave / (1.0 - spec.loss) if leave is not None else None
    bad, out = False, []
    for _ in range(n):
        u = rng.random(5)
        if enter is None:
            lost = u[0] < spec.loss
        else:
            bad = (u[0] >= leave) if bad else (u[0] < enter)
            lost = bad
        delay = max(spec.delay_ms + (2.0 * u[1] - 1.0) * spec.jitter_ms, 0.0) * 1e-3
        out.append(Fate(bool(lost), delay, bool(u[2] < spec.dup), bool(u[3] < spec.reorder)))
    return out


def test_a_clean_channel_skips_draws_that_would_all_be_clean():
    for spec in (ChannelSpec(), ChannelSpec(seed=7), ChannelSpec(burst=4.0, seed=3)):
        assert spec.clean
        assert _drawn(spec, 300) == [CLEAN_FATE] * 300
        assert [Channel(spec, 1, 2).fate(s) for s in range(-1, 299)] == [CLEAN_FATE] * 300
    for lossy in (ChannelSpec(loss=0.3, burst=3.0, jitter_ms=4.0, delay_ms=2.0, dup=0.1, reorder=0.1, seed=5),
                  ChannelSpec(loss=0.1, jitter_ms=9.0, seed=2), ChannelSpec(dup=0.5)):
        want = _drawn(lossy, 300)
        got = [Channel(lossy, 1, 2).fate(s) for s in range(-1, 299)]
        assert [(f.lost, struct.pack("<d", f.delay_s), f.duplicated, f.held_back) for f in got] == \
            [(f.lost, struct.pack("<d", f.delay_s), f.duplicated, f.held_back) for f in want]
        late = Channel(lossy, 1, 2)
        assert late.fate(250) == want[251]  # asked out of order: the same


class _Msg:
    def __init__(self, step):
        self.step, self.t_s = step, step * 0.004


def _run_inbox(inbox, steps):
    out = []
    for k in range(steps):
        newest = inbox.advance(k, lambda j, s: None if (j == 2 and s % 7 == 3) else _Msg(s))
        out.append({j: (m.step if m is not None else None) for j, m in newest.items()})
    return out


def test_the_direct_delivery_is_the_pending_one():
    dt = 0.004
    for model in (NetworkModel(), NetworkModel(partitions=(Partition(0.1, 0.2, frozenset({2})),))):
        direct = StepInbox(model, 1, [0, 2], dt, absent={2: [(10, 20)]})
        general = StepInbox(model, 1, [0, 2], dt, absent={2: [(10, 20)]})
        general._direct = {j: False for j in general._direct}
        assert _run_inbox(direct, 120) == _run_inbox(general, 120)
        assert direct.lost == general.lost
    assert StepInbox(NetworkModel(), 1, [0], dt)._direct == {0: True}


def _parse(path):
    lines = path.read_text().splitlines()
    return lines[0], [[struct.pack("<d", float(v)) for v in line.split(",")] for line in lines[1:]]


def test_csv_floats_read_back_exactly(tmp_path):
    from agents.follower import OuterOutput
    rng = np.random.default_rng(4)
    values = np.concatenate([rng.normal(size=400) * 10.0 ** rng.integers(-8, 8, 400), [0.0, -0.0, 0.1, 5e-324]])
    sw, tw = SeriesWriter(tmp_path / "a.csv", (1.0, -2.0, 0.5)), TruthWriter(tmp_path / "t.csv")
    rows = []
    for k in range(40):
        v = rng.choice(values, 40)
        msg = EstimateMessage.from_flat(1, k, k * 0.004, tuple(v[:FLAT_SIZE].tolist()))
        out = OuterOutput(float(v[21]), v[22:25].copy(), msg, v[25:28].copy(), bool(k % 2))
        sw.row(k, k * 0.004, v[28:31], tuple(v[31:34].tolist()), v[34:37], out if k % 5 else None, k * 4)
        tw.row(k * 4, k * 0.004, rng.choice(values, 12), VehicleState.of_vector(rng.choice(values, 12)),
               float(v[37]), tuple(v[38:40].tolist()) + (0.0,))
        rows.append(v)
    sw.close()
    tw.close()
    series, truth = read_series(tmp_path / "a.csv"), read_truth(tmp_path / "t.csv")
    assert list(series) == CSV_COLUMNS and list(truth) == TRUTH_COLUMNS
    for k, v in enumerate(rows):
        assert series["p_x"][k] == v[28] and series["theta"][k] == v[34]
        if k % 5:
            assert series["p_est_z"][k] == v[M_P_EST + 2] and series["thrust_n"][k] == v[21]
    # every value written with %.17g is the float that was formatted
    header, parsed = _parse(tmp_path / "t.csv")
    assert header == ",".join(TRUTH_COLUMNS) and len(parsed) == 40
    for x in values:
        assert struct.pack("<d", float("%.17g" % x)) == struct.pack("<d", x)
