"""The Python API: a swarm of real processes for scripts and tests, as `formation run` starts it.

    from bridge.api import start_swarm

    with start_swarm("paper", lockstep=True, duration_s=6,
                     controller="examples/linear_consensus.py:LinearConsensus") as run:
        run.advance_to(2.0)              # lockstep: every vehicle at t = 2 s, the swarm held there
        run.telemetry(1)                 # vehicle 1's latest telemetry, as its agent read it
        run.message(2)                   # agent 2's latest EstimateMessage
        summary = run.summary            # runs to the end, stops every process: the --json keys
        t, p = run.series(1)["t_s"], run.series(1)["p_x"]

``start_swarm(scenario, lockstep=..., **options)`` takes every option of `formation run`, by
its name: ``duration_s=6`` or ``duration=6`` is ``--duration 6``, ``fault=["t=6 kill agent 2"]``
(or ``faults=``) is ``--fault 't=6 kill agent 2'``, ``no_gcs=True`` is ``--no-gcs``,
``wind_mps=3`` is ``--wind 3``; a unit suffix (_s, _hz, _m, _mps, _ms, _deg) may be left on or
off. They make the run's configuration (bridge/swarm/config.py RunConfig; a bad one raises
ValueError naming it, bridge/nodes/config.py ConfigError), and the run is checked as the
command checks it (``RunRefused``: a bad scenario, option or
controller; nothing is started). Ports are picked free unless ``port_base`` is given. The
returned ``SwarmRun`` is up and engaged; a lockstep one is held before its first step until
``advance_to`` or the end is asked for.

A process that fails does not raise: ``summary["exit"]`` and ``summary["failures"]`` say what
happened (for a controller: the vehicle, the step and the traceback), and the launcher stops a
run whose controller failed. ``stop`` (and leaving the ``with`` block, whatever happens) stops
every process by PID.
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from agents.messages import FIELDS_3, EstimateMessage
from bridge.cli.run import RunRefused, finish_run, plan_run, preflight
from bridge.runs.series import read_series
from bridge.swarm.children import LaunchError
from bridge.swarm.config import RunConfig
from sim.faults import Fault, FaultError

def run_config(scenario: str, lockstep: bool, options: dict) -> RunConfig:
    """The configuration of `formation run SCENARIO --lockstep|--realtime ...options`; keyword
    names map to the command's options (the module docstring). ValueError naming a bad one."""
    return RunConfig.from_options(scenario, lockstep, options)


class SwarmRun:
    """One swarm started by ``start_swarm`` (the module docstring)."""

    def __init__(self, config: RunConfig) -> None:
        self.config = dataclasses.replace(config, control_stdin=True)  # the agents take UNTIL and QUERY
        self.lockstep = config.lockstep
        self.plan = plan_run(self.config)  # RunRefused: nothing started
        self.scenario = self.plan.scenario
        self.dt_s = 1.0 / self.scenario.outer_rate_hz
        self.n_steps = int(round(self.scenario.duration_s / self.dt_s))
        self.swarm = self.plan.swarm
        self.run_dir: Path = self.plan.out
        self._summary: dict | None = None
        self._record = None
        self._status, self._code = "completed", 0
        self._stopped = False
        self._started_s: float | None = None
        self.t_s = 0.0  # lockstep: where the swarm is held (sim s)

    # -- life cycle --------------------------------------------------------------------------
    def start(self) -> "SwarmRun":
        self._started_s = time.monotonic()
        try:
            preflight(self.scenario)
            self.swarm.start()
            self.swarm.go(epoch=self.config.epoch_unix_s)
        except BaseException:
            self.stop()
            raise
        return self

    def advance_to(self, t_s: float) -> "SwarmRun":
        """Lockstep: run until every vehicle is at sim time t_s (the agents have taken the steps
        before it) and hold the swarm there; t_s at or past the end runs to the end. Real time:
        wait until the swarm's clock reads t_s."""
        self._check_running()
        if not self.lockstep:
            while time.time() - self.swarm.epoch < t_s and self._realtime_live():
                time.sleep(0.02)
            return self
        step = int(round(t_s / self.dt_s))
        if step * self.dt_s < self.t_s - 1e-9:
            raise ValueError(f"the swarm is at t = {self.t_s:g} s already; lockstep goes forward only")
        if step > self.n_steps:
            return self.wait()
        self._gate(step)
        self.t_s = step * self.dt_s
        return self

    def wait(self) -> "SwarmRun":
        """Until the end of the run (every agent done, or ended); then stop every process."""
        if not self._stopped:
            self._gate(None)
            self.stop()
        return self

    def stop(self) -> "SwarmRun":
        """Stop every process by PID (idempotent), write the run's summary."""
        if self._stopped:
            return self
        self._stopped = True
        if self._code == 0 and self.swarm.failures:
            self._status, self._code = "completed, with failed processes", 3
        if self._code == 0 and any(not c.done for c in self.swarm.agents()):
            self._status = "stopped before the end"
        self.swarm.stop()
        wall = time.monotonic() - self._started_s if self._started_s is not None else 0.0
        if self.swarm.children:
            self._record, self._summary, _ = finish_run(self.plan, self._status, self._code, wall)
        self.plan.lock.release()  # (finish_run released it, if it ran)
        return self

    def __enter__(self) -> "SwarmRun":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- reading -----------------------------------------------------------------------------
    def state(self, label: int) -> dict:
        """Agent ``label``'s latest state: its last step, its vehicle's telemetry, its latest
        message, the neighbours it trusts (bridge/cli/agent.py ``state_of``)."""
        self._check_running()
        try:
            return self.swarm.query(label)
        except LaunchError as exc:
            raise RuntimeError(str(exc)) from None

    def telemetry(self, label: int) -> dict | None:
        """Vehicle ``label``'s latest telemetry as its agent read it over MAVLink (the autopilot's
        report, paper's frames): time_boot_ms (the autopilot's clock), t_s (the swarm's),
        p_enu_m, v_enu_mps, att_rad (theta, psi, phi); None for the virtual leader, which has
        no vehicle."""
        tel = self.state(label)["telemetry"]
        if tel is None:
            return None
        return {k: (np.array(v) if isinstance(v, list) else v) for k, v in tel.items()}

    def message(self, label: int) -> EstimateMessage | None:
        """Agent ``label``'s latest published message (None before its first)."""
        m = self.state(label)["message"]
        if m is None:
            return None
        flat = tuple(x for name in FIELDS_3 for x in m[name])
        return EstimateMessage.from_flat(m["label"], m["step"], m["t_s"], flat, None, tuple(m["payload"]))

    def inject_fault(self, spec: str) -> None:
        """Real time: carry out a fault now or at its t ('t=6 kill agent 2', or 'kill agent 2' for
        now). In lockstep faults are part of the run's schedule: give them at start (fault=[...])."""
        if self.lockstep:
            raise ValueError("in lockstep a fault is part of the schedule every agent reads at start (so that the run "
                             "is deterministic): give it as start_swarm(..., fault=['t=6 kill agent 2'])")
        self._check_running()
        text = spec if spec.strip().startswith("t") else f"t={max(time.time() - self.swarm.epoch, 0.0):.3f} {spec}"
        try:
            fault = Fault.parse(text)
        except FaultError as exc:
            raise ValueError(str(exc)) from None
        self.swarm.inject(fault)

    @property
    def summary(self) -> dict:
        """The run's summary, the keys of `formation run --json` (runs to the end first)."""
        self.wait()
        if self._summary is None:
            raise RuntimeError(f"no summary: the run did not log a step ({self._status}); see {self.run_dir}")
        return self._summary

    @property
    def record(self):
        """The run as the reference simulator's RunRecord (arrays by outer step; runs to the end)."""
        _ = self.summary
        return self._record

    def series(self, label: int) -> dict[str, np.ndarray]:
        """Vehicle ``label``'s time series, one numpy array per column of its agent's log
        (bridge/runs/series.py CSV_COLUMNS: step, t_s, p_x.., v_x.., theta.., theta_d.., thrust_n,
        saturated, p_est_x.., v_est_x.., e_est_x.., stamp_ms). Runs to the end first."""
        _ = self.summary
        path = self.run_dir / f"agent{label}.csv"
        if not path.exists():
            raise KeyError(f"no series of vehicle {label} in {self.run_dir}")
        return read_series(path)

    @property
    def pids(self) -> list[int]:
        return self.swarm.pids()

    def logs(self, lines: int = 20) -> dict[str, str]:
        """The tail of each process's log, by process name (an autopilot's: its stderr, then its
        state log vehicle<k>.log)."""
        out = {}
        for c in self.swarm.children:
            text = c.tail(lines)
            state_log = self.run_dir / f"vehicle{c.role[len('autopilot'):]}.log"
            if c.role.startswith("autopilot") and state_log.exists():
                text = "\n".join(filter(None, [text, *state_log.read_text().splitlines()[-lines:]]))
            out[c.name] = text
        return out

    # -- helpers -----------------------------------------------------------------------------
    def _check_running(self) -> None:
        if self._stopped:
            raise RuntimeError("the swarm is stopped")

    def _realtime_live(self) -> bool:
        try:
            return bool(self.swarm.poll())
        except LaunchError as exc:
            self._status, self._code = f"failed: {exc}", 1
            return False

    def _gate(self, step: int | None) -> None:
        try:
            if self.lockstep:
                self.swarm.run_until(step)
            else:
                self.swarm.wait()
        except LaunchError as exc:  # a controller failed (or the run asked to stop on a failure)
            self._status, self._code = f"failed: {exc}", 1
        except BaseException:
            self.stop()
            raise


def start_swarm(scenario: str = "paper", *, lockstep: bool = True, **options) -> SwarmRun:
    """Start a swarm (the module docstring); options as `formation run` takes them."""
    options.setdefault("port_base", 0)
    if options.get("duration_s") is not None and options.get("duration") is not None:
        raise ValueError("give duration_s or duration, not both")
    run = SwarmRun(run_config(scenario, lockstep, options))
    return run.start()


__all__ = ["RunRefused", "SwarmRun", "run_config", "start_swarm"]
