"""The time series of a run directory, each with its one schema, written and read here.

``agent<k>.csv``: one row per outer step of an agent: the step index and sim time, the
autopilot's stamp (time_boot_ms) of the telemetry it used, the vehicle's state as the agent
read it (the autopilot's report: with sensor noise, not the truth), the setpoint it produced,
and the observer's estimates (all in the paper's frames, SI). The virtual leader has no
vehicle and no setpoint: its rows leave those columns NaN and its stamp -1.

``vehicle<k>_truth.csv``: one row per state an autopilot sent its agent (the lockstep reply,
the real-time push of each outer period), by stamp: the plant's true state, what it reported,
the thrust its rotors produced and the wind it flew in. The logs keep both: the report's
formation errors are the truth's, joined to the agent's rows by stamp.

``agent<k>_timing.csv`` (``TIMING_COLUMNS``): one row per outer step of an agent, its step
clock: step, sim time, wall time (monotonic, s) and the age of the oldest neighbour message it
used (sim s). ``agent<k>_trust.csv`` (``TRUST_COLUMNS``): every drop and re-admission of a
neighbour. Both are written whole when the agent ends (``write_table``).
``agent<k>_inputs.json``: a list with one object of input counters per process of that agent
(``append_counters``: a replacement adds its own).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from agents.follower import OuterOutput
from agents.messages import M_P_EST, M_V_EST

CSV_COLUMNS = (["step", "t_s"] + [f"p_{c}" for c in "xyz"] + [f"v_{c}" for c in "xyz"]
               + ["theta", "psi", "phi", "theta_d", "psi_d", "phi_d", "thrust_n", "saturated"]
               + [f"p_est_{c}" for c in "xyz"] + [f"v_est_{c}" for c in "xyz"]
               + [f"e_est_{c}" for c in "xyz"]  # (22): xhat_i - x_i + d_i0, the error the agent steers by
               + ["stamp_ms"])  # the autopilot's time_boot_ms of the telemetry used (-1: none)
OPTIONAL_COLUMNS = {"stamp_ms"}  # absent from series written before it existed

TIMING_COLUMNS = ("step", "t_s", "wall_s", "neighbour_age_s")
TRUST_COLUMNS = ("t_s", "neighbour", "trusted", "reason")

TRUTH_COLUMNS = (["stamp_ms", "t_s"] + [f"p_{c}" for c in "xyz"] + [f"v_{c}" for c in "xyz"]
                 + ["theta", "psi", "phi"] + [f"p_meas_{c}" for c in "xyz"] + [f"v_meas_{c}" for c in "xyz"]
                 + ["theta_meas", "psi_meas", "phi_meas", "thrust_produced_n"] + [f"wind_{c}" for c in "xyz"])


# The floats of a row, written with 17 significant digits: enough for every double, so a row reads
# back (float(), np.genfromtxt) to exactly the floats written, as repr's shortest digits do, without
# repr's search for the shortest digits on every row of every step (an agent's and its autopilot's;
# the cost: docs/results/agent-logs.md). t_s keeps repr: a multiple of the outer step reads shorter
# so ("0.004", not "0.0040000000000000001"), and repr finds short digits cheaply.
_G17 = "%.17g"


def _floats(a) -> list:
    """A vector's values as Python floats (an array's by tolist, cheaper than float() on each)."""
    return a.tolist() if type(a) is np.ndarray and a.dtype == np.float64 else list(map(float, a))


class _Rows:
    """A CSV file written FLUSH_ROWS rows at a time (one write, not one per step) and at close."""

    FLUSH_ROWS = 50

    def __init__(self, path: Path | None, columns, append: bool = False) -> None:
        """append: go on with an existing file (a replacement process of the same vehicle)."""
        self._f = None
        self._lines: list[str] = []
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            more = append and path.exists() and path.stat().st_size > 0
            self._f = open(path, "a" if more else "w")  # noqa: SIM115
            if not more:
                self._f.write(",".join(columns) + "\n")

    def _add(self, line: str) -> None:
        self._lines.append(line)
        if len(self._lines) >= self.FLUSH_ROWS:
            self.flush()

    def flush(self) -> None:
        if self._f is None:
            return
        self._f.write("".join(line + "\n" for line in self._lines))
        self._f.flush()
        self._lines.clear()

    def close(self) -> None:
        if self._f is not None:
            self.flush()
            self._f.close()
            self._f = None


class SeriesWriter(_Rows):
    """agent<k>.csv; an agent stopped by a signal closes its writer, so an interrupted run
    still leaves every completed step."""

    # k, t, p, v, att, att_d, thrust, saturated, p_est, v_est, e_est, stamp (CSV_COLUMNS); floats exact (_G17)
    _FMT = "%d,%r," + ",".join([_G17] * 13) + ",%d," + ",".join([_G17] * 9) + ",%d"
    _IDLE = "%d,%r," + ",".join([_G17] * 9) + ",nan" * 4 + ",0" + ",nan" * 9 + ",%d"  # a row without a control step

    def __init__(self, path: Path | None, offset_m=(0.0, 0.0, 0.0), append: bool = False) -> None:
        super().__init__(path, CSV_COLUMNS, append)
        self.offset_m = tuple(float(c) for c in offset_m)

    def row(self, k: int, t: float, p, v, att, out: OuterOutput | None, stamp_ms: int = -1) -> None:
        if self._f is None:
            return
        p, v, att = _floats(p), _floats(v), _floats(att)
        if out is None:
            self._add(self._IDLE % (k, t, *p, *v, *att, stamp_ms))
            return
        f = out.message.flat
        pe, ve = f[M_P_EST:M_P_EST + 3], f[M_V_EST:M_V_EST + 3]
        d = self.offset_m
        self._add(self._FMT % (k, t, *p, *v, *att, *out.att_d_rad.tolist(), out.thrust_n, out.saturated,
                               *pe, *ve, pe[0] - p[0] + d[0], pe[1] - p[1] + d[1], pe[2] - p[2] + d[2],
                               stamp_ms))


class TruthWriter(_Rows):
    """vehicle<k>_truth.csv, one row per stamp (a state sent twice at one stamp is logged once)."""

    # stamp, t (repr), then the state values (_G17): truth (9), report (9), thrust and wind (4)
    _NINE = ",".join([_G17] * 9)
    _TAIL = "," + ",".join([_G17] * 4)

    def __init__(self, path: Path | None) -> None:
        super().__init__(path, TRUTH_COLUMNS)
        self._last_stamp: int | None = None

    def row(self, stamp_ms: int, t_s: float, truth_x, measured, produced_thrust_n: float, wind_enu_mps) -> None:
        """truth_x: the true 12-state (the first 9 are logged); measured: the reported
        VehicleState; the produced thrust (N) and the wind (ENU, m/s)."""
        if self._f is None or stamp_ms == self._last_stamp:
            return
        self._last_stamp = stamp_ms
        x = _floats(truth_x[:9])
        m = measured.p_enu_m.tolist() + measured.v_enu_mps.tolist() + measured.att_rad.tolist()
        tail = self._TAIL % (float(produced_thrust_n), *map(float, wind_enu_mps))
        truth = self._NINE % tuple(x)
        # Without sensor noise the report is the truth: its nine values are written once and the
        # text used twice. Equal floats with no zero among them are the same doubles (a zero's
        # sign is the one thing == does not see; NaN is never equal), so the text is the same.
        same = m == x and 0.0 not in x
        self._add("%d,%r," % (stamp_ms, t_s) + truth + "," + (truth if same else self._NINE % tuple(m)) + tail)


def _cell(x) -> str:
    """A table cell: a number as repr writes it (exact), a string quoted (its quotes made ')."""
    return '"' + x.replace('"', "'") + '"' if isinstance(x, str) else repr(x)


def write_table(path: Path, columns, rows, append: bool = False) -> None:
    """A small CSV written at once (``TIMING_COLUMNS``, ``TRUST_COLUMNS``); append: go on with
    an existing file (a replacement process of the same agent) without a second header."""
    new = not (append and path.exists())
    with open(path, "w" if new else "a") as f:
        if new:
            f.write(",".join(columns) + "\n")
        for row in rows:
            f.write(",".join(_cell(x) for x in row) + "\n")


def append_counters(path: Path, counters: dict, append: bool = False) -> None:
    """``agent<k>_inputs.json``: this process's counters added to the list of an earlier
    process's (append) or as the first."""
    runs = json.loads(path.read_text()) if append and path.exists() else []
    path.write_text(json.dumps(runs + [{str(k): v for k, v in counters.items()}], indent=1))


class EmptySeries(ValueError):
    """A series file with its header only: its process logged no step (it died before its first)."""


def _read(path: Path, columns, optional=frozenset(), what: str = "series") -> dict[str, np.ndarray]:
    data = np.genfromtxt(path, delimiter=",", names=True, dtype=float, invalid_raise=False)
    data = np.atleast_1d(data)
    names = data.dtype.names or ()
    missing = [c for c in columns if c not in names and c not in optional]
    if missing:
        raise ValueError(f"{path}: not {what} (missing columns {missing})")
    if data.size == 0 or data.shape == ():
        raise EmptySeries(f"{path}: no row (the {what.split()[-1]} logged no step)")
    return {c: data[c] for c in columns if c in names}


def read_series(path: Path) -> dict[str, np.ndarray]:
    """An agent's series; a series without stamps (older runs) gets them from its sim time."""
    out = _read(path, CSV_COLUMNS, OPTIONAL_COLUMNS, "an agent series")
    if "stamp_ms" not in out:
        out["stamp_ms"] = np.round(out["t_s"] * 1000.0)
    return out


def read_truth(path: Path) -> dict[str, np.ndarray]:
    return _read(path, TRUTH_COLUMNS, what="a vehicle's truth series")
