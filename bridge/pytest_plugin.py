"""The pytest plugin of formation-sitl (the ``pytest11`` entry point ``formation`` in
pyproject.toml: installing the package installs it): the ``formation_swarm`` fixture.

    def test_my_controller_forms(formation_swarm):
        run = formation_swarm("paper", lockstep=True, duration_s=6,
                              controller="my_controller.py:MyController")
        assert max(run.summary["final_position_error_m"].values()) < 0.01

``formation_swarm(scenario, lockstep=True, **options)`` is bridge/api.py ``start_swarm``: any
scenario, every option of `formation run` by name, free ports, the run directory under the
test's ``tmp_path`` (``out_dir`` to choose another). It returns the started ``SwarmRun``
(``.summary``: the --json keys; ``.series(label)``: that vehicle's time series as numpy
arrays; ``.advance_to(t_s)``, ``.telemetry(label)``, ``.message(label)``). After the test,
whatever happened, every swarm it started is stopped, every process by PID. When the test
fails, its report gets each run's summary and the tail of each process's log.
"""
from __future__ import annotations

import json

import pytest

_RUNS = pytest.StashKey[list]()
LOG_LINES = 15  # per process, in a failed test's report


@pytest.fixture
def formation_swarm(request, tmp_path):
    """A factory of swarms, torn down after the test (the module docstring).

    Yields
    ------
    callable
        ``start(scenario="paper", *, lockstep=True, **options) -> SwarmRun``: starts a swarm as
        ``bridge.api.start_swarm`` does, with ``out_dir`` under the test's ``tmp_path`` unless
        given. Every swarm it started is stopped after the test, whatever happened; when the
        test fails, its report gets each run's summary and the last ``LOG_LINES`` lines of each
        process's log.
    """
    runs = []
    request.node.stash[_RUNS] = runs

    def start(scenario: str = "paper", *, lockstep: bool = True, **options):
        from bridge.api import start_swarm  # here: a session that never starts a swarm loads nothing

        options.setdefault("out_dir", tmp_path / f"swarm{len(runs)}")
        run = start_swarm(scenario, lockstep=lockstep, **options)
        runs.append(run)
        return run

    try:
        yield start
    finally:
        for run in runs:
            run.stop()


def summary_text(summary: dict) -> str:
    """A run's summary as text, one key per line.

    Parameters
    ----------
    summary : dict
        A run's summary (``SwarmRun.summary``: the keys of ``formation run --json``).

    Returns
    -------
    str
        ``key: value`` lines, each value as compact JSON.
    """
    return "\n".join(f"{key}: {json.dumps(value, separators=(', ', ': '))}" for key, value in summary.items())


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    runs = item.stash.get(_RUNS, None)
    if not runs or not report.failed:
        return
    for i, run in enumerate(runs):
        name = f"formation swarm {i} ({run.run_dir})"
        try:
            run.stop()  # the summary of what it did until now
            text = summary_text(run._summary) if run._summary is not None else "no summary: the run logged no step"
        except Exception as exc:  # the report must still be made
            text = f"no summary: {type(exc).__name__}: {exc}"
        report.sections.append((f"{name}: summary", text))
        for process, tail in run.logs(LOG_LINES).items():
            report.sections.append((f"{name}: {process} log (last {LOG_LINES} lines)", tail or "(empty)"))
