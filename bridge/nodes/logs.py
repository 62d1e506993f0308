"""What the run directory keeps of one agent process (schemas in bridge/runs/series.py):

``agent<k>.csv``, one row per outer step, written as the agent steps (``row``), so that an agent
stopped by a signal still leaves every completed step; its step clock ``agent<k>_timing.csv``
(``step_clock``), its neighbour-trust changes ``agent<k>_trust.csv`` and its input counters
``agent<k>_inputs.json``, written at ``close``. A replacement process (join_step > 0) appends to
its predecessor's files. Without a run directory nothing is written.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

from bridge.runs.series import TIMING_COLUMNS, TRUST_COLUMNS, SeriesWriter, append_counters, write_table


class AgentLogs:
    """The log writers of agent ``label`` in ``out_dir`` (None: none)."""

    def __init__(self, out_dir: Path | None, label: int, offset_m, append: bool) -> None:
        """offset_m: the vehicle's formation offset d_i0 (ENU, m), for the series' e_est."""
        self._append = append
        self.series = SeriesWriter(out_dir / f"agent{label}.csv" if out_dir else None, offset_m, append=append)
        self.row = self.series.row  # (k, t, p, v, att, out, stamp_ms): one agent<k>.csv row
        self._paths = {kind: out_dir / f"agent{label}_{kind}" for kind in ("timing.csv", "trust.csv", "inputs.json")} \
            if out_dir else {}
        # (step, sim t, wall monotonic, oldest neighbour message age in sim s at use), per step
        self.timing: list[tuple[int, float, float, float]] = []

    def step_clock(self, k: int, t_s: float, neighbour_age_s: float = 0.0) -> None:
        """Step k at sim time t_s starts now (wall, monotonic)."""
        self.timing.append((k, t_s, time.monotonic(), neighbour_age_s))

    def close(self, trust_changes, counters: Callable[[], dict]) -> None:
        """Close the series; write the step clock, the trust changes (agents/trust.py
        TrustChange) and the input counters (``counters()``, asked only when there is a run
        directory to write them to)."""
        self.series.close()
        if not self._paths:
            return
        write_table(self._paths["timing.csv"], TIMING_COLUMNS, self.timing, self._append)
        write_table(self._paths["trust.csv"], TRUST_COLUMNS,
                    [(c.t_s, c.neighbour, int(c.trusted), c.reason) for c in trust_changes], self._append)
        append_counters(self._paths["inputs.json"], counters(), self._append)
