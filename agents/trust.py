"""Which neighbours an agent steers by now (docs/design/faults-network.md): the switching topology of the
paper's future work.

A neighbour is trusted while its newest message is at most ``timeout_s`` old (sim time) and it
is not known gone (its liveliness token withdrawn). An untrusted neighbour is out of the sums
of (10)-(12) and (19)-(21) (its a_ij of (6) is 0) instead of being extrapolated beyond the
bound; it is back with its next fresh message, and, once it has been out, only when it is back
in formation: its own formation error (22), e_j = xhat_j - x_j + d_j0 from its message, at most
``readmit_margin_m`` more than this agent's. A neighbour that comes back far from its slot (its
vehicle held while its agent was hung, or it was cut off) would otherwise pull the others off
theirs through the relative terms of (19)-(21); kept out, it flies back on its own law, by the
neighbours it trusts, and is taken back once it is there. Every change is kept, with its sim
time and reason, for the agent's log and the run directory.
"""
from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class TrustChange:
    t_s: float
    neighbour: int
    trusted: bool  # False: dropped; True: re-admitted
    reason: str


def formation_error_m(msg, offset_m, t_s: float) -> float:
    """|e| of (22) a message says its sender steers by, brought to t_s: |xhat - x + d_i0|."""
    p_est, _, p, _ = msg.predicted_xyz(t_s)
    return math.sqrt(sum((p_est[a] - p[a] + offset_m[a]) ** 2 for a in range(3)))


class NeighbourTrust:
    """offsets_m: every label's d_i0 (for the re-admission test); readmit_margin_m None: a
    neighbour is taken back with its first fresh message."""

    def __init__(self, neighbours, timeout_s: float, offsets_m=None, readmit_margin_m: float | None = None) -> None:
        if not timeout_s > 0.0:
            raise ValueError(f"neighbour timeout must be positive, got {timeout_s}")
        if readmit_margin_m is not None and (offsets_m is None or not readmit_margin_m >= 0.0):
            raise ValueError("a re-admission margin needs the offsets and must be >= 0")
        self.neighbours = tuple(sorted(neighbours))
        self.timeout_s = float(timeout_s)
        self.offsets_m = {j: tuple(float(c) for c in v) for j, v in (offsets_m or {}).items()}
        self.readmit_margin_m = readmit_margin_m
        self.trusted: set[int] = set()
        self._seen: set[int] = set()  # admitted at least once (the first admission is no change)
        self.changes: list[TrustChange] = []

    def inbox(self, t_s: float, latest: dict, gone=frozenset(), own_error_m: float = 0.0) -> dict:
        """The messages of the neighbours trusted at t_s, from each one's newest (or None).
        own_error_m: this agent's own formation error |e| (22) now (for re-admissions)."""
        out = {}
        for j in self.neighbours:
            msg = latest.get(j)
            if j in gone:
                ok, why = False, "its liveliness token is gone"
            elif msg is None:
                ok, why = False, "no message yet"
            elif t_s - msg.t_s > self.timeout_s + 1e-9:
                ok, why = False, f"its newest message is {t_s - msg.t_s:.3f} s old (bound {self.timeout_s:g} s)"
            elif j in self._seen and j not in self.trusted and self.readmit_margin_m is not None and j != 0 \
                    and (err := formation_error_m(msg, self.offsets_m[j], t_s)) > own_error_m + self.readmit_margin_m:
                ok, why = False, f"fresh, but {err:.2f} m off its slot"
            else:
                ok, why = True, "a fresh message, in formation" if j in self._seen else "a fresh message"
            if ok:
                out[j] = msg
                if j not in self.trusted:
                    self.trusted.add(j)
                    if j in self._seen:
                        self.changes.append(TrustChange(t_s, j, True, why))
                    self._seen.add(j)
            elif j in self.trusted:
                self.trusted.discard(j)
                self.changes.append(TrustChange(t_s, j, False, why))
        return out

    @property
    def change_count(self) -> int:
        """Drops plus re-admissions so far."""
        return len(self.changes)
