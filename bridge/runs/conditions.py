"""Named conditions a campaign runs (`formation campaign`, bridge/runs/campaign.py): the default
matrix of a degraded network and scheduled faults, the robustness table of
docs/results/robustness.md, and the sweeps that find where the formation stops forming.

A ``Condition`` is a name, the text of its table row and options on top of the scenario: the
keys bridge/scenario/overrides.py ``apply_overrides`` takes (the command line's options: ``net``,
``partition``, ``fault``, ``link_net``, the disturbances of bridge/scenario/flags.py, ...;
``flags()`` gives them as flags). ``FAULT_MATRIX`` is the campaign's default;
``ROBUSTNESS_TABLE`` is that robustness table (benchmarks/robustness_table.py runs it);
``SWEEPS`` holds one list of conditions per disturbance or impairment, ordered by strength. ``verdict``
says what a run's summary (bridge/runs/report.py ``summarize``) shows.

A campaign runs a condition as ``condition.apply(scenario)`` in the reference simulator, or
passes ``condition.flags()`` to ``formation run``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from bridge.scenario.flags import override_flags
from bridge.scenario.overrides import OPTION_KEYS, apply_overrides
from sim.scenario import Scenario

# "Forms": every follower's steady error below this fraction of its smallest offset |d_i0|.
FORMS_FRACTION = 0.1


@dataclass(frozen=True)
class Condition:
    name: str  # a short id: "wind-6-moderate"
    label: str  # its row in the table
    overrides: dict = field(default_factory=dict)  # apply_overrides keys, values as the command line gives them

    def __post_init__(self) -> None:
        unknown = sorted(set(self.overrides) - set(OPTION_KEYS))
        if unknown:
            raise ValueError(f"condition {self.name}: unknown override(s) {unknown}; known: {list(OPTION_KEYS)}")

    def apply(self, scenario: Scenario) -> Scenario:
        return apply_overrides(scenario, self.overrides)

    def flags(self) -> list[str]:
        """The command-line options that give it (`formation run paper --lockstep ...`)."""
        return override_flags(self.overrides)

    @property
    def has_process_faults(self) -> bool:
        """Kills, hangs, restarts or a lossy MAVLink link: only the swarm's processes run those."""
        return bool(self.overrides.get("fault")) or bool(self.overrides.get("link_net"))


# The campaign's default: `paper` with a degraded network and scheduled faults (at 250 Hz a
# step is 4 ms: delay_ms=4 is one step more than the exchange's own one-step delay).
FAULT_MATRIX: tuple[Condition, ...] = (
    Condition("clean", "no fault"),
    Condition("loss-10", "10% estimate loss", {"net": "loss=0.1,seed=1"}),
    Condition("loss-30", "30% estimate loss", {"net": "loss=0.3,seed=1"}),
    Condition("loss-50", "50% estimate loss", {"net": "loss=0.5,seed=1"}),
    Condition("burst-20", "20% loss in bursts of 5 steps", {"net": "loss=0.2,burst=5,seed=1"}),
    Condition("delay-4ms", "4 ms delay (2 steps in all)", {"net": "delay_ms=4"}),
    Condition("delay-8ms", "8 ms delay (3 steps in all)", {"net": "delay_ms=8"}),
    Condition("jitter", "4 +- 4 ms delay", {"net": "delay_ms=4,jitter_ms=4,seed=1"}),
    Condition("dup-reorder", "10% duplicated, 10% reordered", {"net": "dup=0.1,reorder=0.1,seed=1"}),
    Condition("partition-3", "follower 3 cut off from 6 to 8 s", {"partition": ["6:8:3"]}),
    Condition("kill-restart-2", "agent 2 killed at 6 s, restarted at 8 s",
              {"fault": ["t=6 kill agent 2", "t=8 restart agent 2"]}),
    Condition("stop-2", "agent 2 hung for 2 s at 6 s", {"fault": ["t=6 stop agent 2 for 2 s"]}),
    Condition("kill-autopilot-3", "autopilot 3 killed at 6 s", {"fault": ["t=6 kill autopilot 3"]}),
    Condition("link-loss-10", "10% loss on every agent-autopilot link", {"link_net": "loss=0.1,seed=1"}),
)


# The robustness table (docs/results/robustness.md): paper, realistic profile. Turbulence grows with the wind (MIL-F-8785C's
# light / moderate / severe are W20 = 15 / 30 / 45 kt); "calm, light turbulence" is gusts alone.
ROBUSTNESS_TABLE: tuple[Condition, ...] = (
    Condition("nominal", "the model (no disturbance)"),
    Condition("wind-0-light", "wind 0 m/s, light turbulence", {"wind_mps": 0.0, "turbulence": "light"}),
    Condition("wind-3-light", "wind 3 m/s, light turbulence", {"wind_mps": 3.0, "turbulence": "light"}),
    Condition("wind-6-moderate", "wind 6 m/s, moderate turbulence", {"wind_mps": 6.0, "turbulence": "moderate"}),
    Condition("wind-10-severe", "wind 10 m/s, severe turbulence", {"wind_mps": 10.0, "turbulence": "severe"}),
    Condition("mass-0.8", "mass -20%", {"mass_ratio": 0.8}),
    Condition("mass-1.2", "mass +20%", {"mass_ratio": 1.2}),
    Condition("lag-20", "thrust lag 20 ms", {"thrust_lag_ms": 20.0}),
    Condition("lag-50", "thrust lag 50 ms", {"thrust_lag_ms": 50.0}),
    Condition("noise-0.01", "position noise 1 cm", {"pos_noise_m": 0.01}),
    Condition("noise-0.05", "position noise 5 cm", {"pos_noise_m": 0.05}),
)


def _sweep(key: str, values, fmt: str, extra: dict | None = None) -> tuple[Condition, ...]:
    """Conditions of one disturbance option at several strengths."""
    return tuple(Condition(f"{key}-{v:g}", fmt.format(v), {key: v, **(extra or {})}) for v in values)


# One list per disturbance, by strength, past the table's values: where does it stop forming?
SWEEPS: dict[str, tuple[Condition, ...]] = {
    "loss": tuple(Condition(f"loss-{p:g}", f"{100 * p:g}% estimate loss", {"net": f"loss={p:g},seed=1"})
                  for p in (0.1, 0.3, 0.5, 0.7, 0.8, 0.9, 0.95)),
    "burst": tuple(Condition(f"burst-{b:g}", f"20% loss in bursts of {b:g} steps", {"net": f"loss=0.2,burst={b:g},seed=1"})
                   for b in (2.0, 5.0, 10.0, 25.0, 50.0)),
    "delay": tuple(Condition(f"delay-{d:g}ms", f"{d:g} ms delay", {"net": f"delay_ms={d:g}"})
                   for d in (4.0, 8.0, 12.0, 20.0, 40.0, 80.0)),
    "wind": _sweep("wind_mps", (5.0, 10.0, 15.0, 20.0, 25.0, 30.0), "wind {:g} m/s, severe turbulence",
                   {"turbulence": "severe"}),
    "wind, quadratic drag": _sweep("wind_mps", (5.0, 10.0, 15.0, 20.0, 25.0),
                                   "wind {:g} m/s, severe, c_q = 0.02 kg/m", {"turbulence": "severe",
                                                                               "drag_quadratic_kgpm": 0.02}),
    "mass": _sweep("mass_ratio", (0.4, 0.5, 0.6, 0.8, 1.2, 1.5, 2.0, 2.4), "mass x{:g}"),
    "lag": _sweep("thrust_lag_ms", (1.0, 5.0, 10.0, 20.0, 50.0, 100.0, 150.0, 200.0), "thrust lag {:g} ms"),
    "noise": _sweep("pos_noise_m", (0.01, 0.02, 0.05, 0.1, 0.2, 0.5), "position noise {:g} m"),
}


def forms_limit_m(scenario: Scenario) -> float:
    """The steady error below which the formation counts as formed: FORMS_FRACTION of the
    smallest follower offset |d_i0| (1 m for the paper's 10 m offsets)."""
    return FORMS_FRACTION * min(math.sqrt(sum(c * c for c in f.offset_m)) for f in scenario.followers)


def verdict(summary: dict, scenario: Scenario) -> str:
    """'settles' (every follower's position error settles into the settling band: the paper's
    finite-time claim, to that band), 'forms' (it does not, but every steady error stays below
    ``forms_limit_m``), or 'does not form'."""
    steady = list(summary["steady_max_m"].values())
    if not all(v is not None and math.isfinite(v) for v in steady) or max(steady) >= forms_limit_m(scenario):
        return "does not form"
    settled = all(v is not None for vals in summary["formation_band_settling_s"].values() for v in vals)
    return "settles" if settled else "forms"
