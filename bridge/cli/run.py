"""`formation run SCENARIO`: the whole swarm as real processes, then the paper's report.

Starts every vehicle's autopilot and agent (leader included), prints how to attach a ground
station, shows progress, and at the end or on Ctrl-C stops every child by PID. Writes a run
directory (bridge/runs/run_dir.py) and prints the same Table 5 / Table 6 report as `formation
simulate`, built from what the agents logged, plus the largest position difference from the
in-process reference simulator run on the same scenario (``max_deviation_from_reference_m``).
The flags make one RunConfig (bridge/swarm/config.py: every flag's dest is a field), which the
launcher is handed whole.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from agents.controller import ControllerError
from bridge.cli.disturbance_args import add_disturbance_arguments, disturbance_overrides
from bridge.nodes.config import DEFAULT_PROFILE, EXCHANGES, LEADER_KINDS, ConfigError
from bridge.runs.json_file import write_json
from bridge.swarm.children import LaunchError
from bridge.swarm.config import DEFAULT_LINK_TIMEOUT_S, RunConfig
from bridge.swarm.fork_server import SPAWN_MODES
from bridge.runs.host_load import cpu_ticks, shares_pct
from bridge.swarm.launcher import Swarm
from bridge.runs.report import format_report, summarize
from bridge.runs.run_dir import fault_summary, load_record, scenario_of, step_timings
from bridge.swarm.run_lock import RunDirInUse, RunDirLock
from bridge.cli.options import add_controller_arguments, add_fault_arguments, add_network_arguments
from sim.scenario import ScenarioError
from bridge.scenario.overrides import apply_overrides
from bridge.scenario.reader import load_scenario
from sim.engine import simulate as simulate_reference
from sim.reference import load_swarm_kernels
from sim.scenario import Scenario


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="built-in name (e.g. paper) or a TOML file")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="lockstep", action="store_true", help="deterministic, faster than real time")
    mode.add_argument("--realtime", dest="lockstep", action="store_false", help="sim time follows the clock (default)")
    p.set_defaults(lockstep=False)
    p.add_argument("--duration", dest="duration_s", type=float, metavar="S", help="simulated seconds (default: the scenario's)")
    p.add_argument("--profile", default=DEFAULT_PROFILE,
                   help="actuator profile (default realistic: MAVLink's normalized thrust cannot carry the ideal one)")
    p.add_argument("--leader", dest="leader_kind", choices=LEADER_KINDS, help="the leader: the trajectory alone, or flown on a vehicle (a scenario's [mission] is flown by its autopilot: vehicle)")
    p.add_argument("--outer-rate", dest="outer_rate_hz", type=float, metavar="HZ", help="override time.outer_rate_hz")
    p.add_argument("--exchange", choices=EXCHANGES,
                   help="override observer.exchange: how followers exchange the observer's rates")
    p.add_argument("--out", dest="out_dir", metavar="DIR", help="run directory (default runs/<scenario>-<time>)")
    p.add_argument("--port-base", type=int, default=None, help="shift every port; 0 = free ports")
    p.add_argument("--gcs", default="default", metavar="HOST:PORT",
                   help="where the autopilots send ground-station traffic (default 127.0.0.1:14550 + port base)")
    p.add_argument("--no-gcs", action="store_true", help="no ground-station link")
    p.add_argument("--zenoh-router", metavar="ENDPOINT",
                   help="agents connect to this Zenoh router (e.g. tcp/127.0.0.1:7447) instead of a local peer mesh")
    add_network_arguments(p, link=True)
    add_fault_arguments(p)
    add_controller_arguments(p)
    p.add_argument("--link-timeout", dest="link_timeout_s", type=float, default=DEFAULT_LINK_TIMEOUT_S, metavar="S",
                   help="wall seconds before an agent gives up on a silent autopilot or neighbour (default 10)")
    p.add_argument("--spawn", choices=SPAWN_MODES, default="fork",
                   help="fork: every agent and autopilot is a fork of one process that imported everything and "
                        "loaded the compiled kernels (fast start, shared memory); exec: each is a new interpreter")
    p.add_argument("--stop-on-failure", action="store_true",
                   help="stop the whole swarm when a child fails (default: name it and keep the rest flying)")
    p.add_argument("--zenoh-tls-ca", metavar="FILE", help="TLS to the router: the CA that signed its certificate")
    p.add_argument("--zenoh-auth", metavar="FILE",
                   help="user:password lines; agent k logs in to the router as agent<k> (never on the command line)")
    p.add_argument("--vehicles", metavar="LABELS",
                   help="only these labels' autopilots and agents on this host, e.g. 0,1 (the rest run elsewhere; "
                        "needs --zenoh-router); merge the hosts' run directories with `formation report DIR...`")
    p.add_argument("--signing", action="store_true",
                   help="MAVLink 2 signing: one key per vehicle (in DIR/keys, mode 0600), for its autopilot and agent")
    p.add_argument("--key-dir", metavar="DIR",
                   help="with --signing: take vehicle<k>.key from DIR (made there, with vehicle<k>.passphrase for "
                        "MAVProxy, where missing)")
    p.add_argument("--epoch", dest="epoch_unix_s", type=float, metavar="UNIX_S",
                   help="real time: the swarm's t = 0, the same on every host (default: 2 s after this host is ready)")
    p.add_argument("--clock-offset", dest="clock_offset_s", type=float, default=0.0, metavar="S",
                   help="real time: shift this host's agents' wall clock by S seconds (emulates unsynchronised hosts)")
    p.add_argument("--max-clock-skew", dest="max_clock_skew_s", type=float, default=None, metavar="S",
                   help="real time through a router: agents refuse to engage if their host's clock is more than S "
                        "seconds off the router's (default 0.01; 0: do not check)")
    p.add_argument("--plot", action="store_true", help="write the figures into the run directory")
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the tables")
    add_disturbance_arguments(p)


def parse_vehicles(text: str, scenario) -> list[int]:
    """``0,1`` -> [0, 1]: labels of the scenario, each once."""
    try:
        labels = [int(x) for x in text.split(",")]
    except ValueError:
        raise ValueError(f"--vehicles must be labels like 0,1, got {text!r}") from None
    unknown = sorted(set(labels) - set(scenario.labels))
    if unknown or len(set(labels)) != len(labels) or not labels:
        raise ValueError(f"--vehicles {text!r}: labels must be distinct and among {list(scenario.labels)}"
                         + (f" ({unknown} are not)" if unknown else ""))
    return sorted(labels)


def signing_keys(scenario, vehicles, key_dir: Path) -> dict[int, Path]:
    """The key file of every vehicle of this host (not the virtual leader, which has none)."""
    from bridge.mavlink.signing import ensure_vehicle_keys

    labels = [k for k in (vehicles if vehicles is not None else scenario.labels)
              if not (k == 0 and scenario.leader_kind == "virtual")]
    return {k: p.resolve() for k, p in ensure_vehicle_keys(key_dir, labels).items()}


def reference_deviations_m(record) -> tuple[float | None, float | None]:
    """Largest |p_run - p_reference| over followers and steps (same scenario, same profile, same
    seeds, the same emulated network): of the true positions, and of the positions the agents
    read (with sensor noise, the autopilots' reports); None for a run with process faults,
    which the reference does not run, and for one whose controller failed (in the reference it
    fails at the same step)."""
    if record.scenario.faults:
        return None, None
    s = record.scenario.with_overrides(duration_s=float(record.t_s[-1]) if len(record.t_s) > 1 else 0.0)
    try:
        ref = simulate_reference(s, float(record.t_s[-1]))  # the compiled loop where it covers the run
    except ControllerError:
        return None, None
    n = min(len(ref.t_s), len(record.t_s))
    truth = float(np.abs(ref.p_m[:n] - record.p_m[:n]).max())
    ref_meas = ref.p_m if ref.p_meas_m is None else ref.p_meas_m
    run_meas = record.p_m if record.p_meas_m is None else record.p_meas_m
    return truth, float(np.abs(ref_meas[:n] - run_meas[:n]).max())


STEAL_WARN_PCT = 10.0  # a host taking this share of the machine's CPU is named in the report


def stepping_rate(*run_dirs: Path) -> float | None:
    """Sim seconds per wall second while the swarm stepped (start-up and report excluded): the
    slowest agent's, from its step clock (agent<k>_timing.csv)."""
    rates = []
    for t in step_timings(*run_dirs):
        if t.size > 10 and t["wall_s"][-1] > t["wall_s"][1]:
            rates.append((t["t_s"][-1] - t["t_s"][1]) / (t["wall_s"][-1] - t["wall_s"][1]))
    return min(rates) if rates else None


def build_summary(run_dir: Path, wall_s: float | None = None, more_dirs: tuple[Path, ...] = ()) -> tuple[object, dict]:
    """The report of one run directory, or of several hosts' directories of one run, merged."""
    record = load_record(run_dir, *more_dirs)
    s, meta = scenario_of(run_dir)
    summary = summarize(record, wall_s if wall_s is not None else meta.get("wall_s", 0.0), np.random.default_rng(0))
    summary["mode"] = meta.get("mode")
    summary["run_dir"] = str(run_dir)
    if more_dirs:
        summary["run_dirs"] = [str(d) for d in (run_dir, *more_dirs)]
    truth_dev, measured_dev = reference_deviations_m(record)
    summary["max_deviation_from_reference_m"] = truth_dev
    summary["max_measured_deviation_from_reference_m"] = measured_dev
    metas = [meta] + [json.loads((d / "run.json").read_text()) for d in more_dirs]  # each host's run.json
    exits = [m.get("exit", "completed") for m in metas]
    summary["exit"] = next((e for e in exits if e != "completed"), "completed")
    summary["stepping_x_real_time"] = stepping_rate(run_dir, *more_dirs)
    summary["machine"] = meta.get("machine")  # this host's, from GO to the report (bridge/runs/host_load.py)
    if more_dirs:  # a swarm over several hosts: each host's, in the order of summary["run_dirs"]
        summary["machines"] = [m.get("machine") for m in metas]
    summary.update(fault_summary([run_dir, *more_dirs], s, meta))
    return record, summary


def print_summary(summary: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary, indent=2))
        return
    print(format_report(summary))
    rate = summary.get("stepping_x_real_time")
    dev = summary["max_deviation_from_reference_m"]
    print(f"  mode {summary['mode']}" + (f", stepping at {rate:.2f}x real time" if rate else "")
          + " (the wall time above includes start-up); largest position difference from the reference simulator: "
          + (f"{dev:.3e} m" if dev is not None else "none (the reference runs no process faults)"))
    for f in summary.get("faults", []):
        print(f"  fault {f['fault']}: {f['done']}" + (f" (pid {f['pid']})" if f.get("pid") else ""))
    for f in summary.get("failures", []):
        print(f"  FAILED {f['process']} (exit code {f['code']}): {f['why'].splitlines()[-1] if f['why'] else ''}")
    changes = {k: v for k, v in summary.get("neighbour_changes", {}).items() if v}
    if changes or any(summary.get("messages_lost", {}).values()):
        print(f"  neighbour drops + re-admissions {changes or 'none'}; estimates lost {summary['messages_lost']}; "
              f"first offboard-loss failsafe (sim s) {summary['failsafe_s']}")
    print(f"  processes left after the run: {summary.get('processes_left')}")
    machines = summary.get("machines") or [summary.get("machine")]
    for run_dir, m in zip(summary.get("run_dirs") or [summary.get("run_dir")], machines):
        if not m:
            continue
        where = f" of {run_dir}" if len(machines) > 1 else ""
        print(f"  the machine{where} from GO to the report: {m['cores']} cores, {m['busy_pct']:.0f}% busy, "
              f"{m['idle_pct']:.0f}% idle, {m['steal_pct']:.0f}% taken by its host (steal)"
              + ("; a shared virtual machine's host took much of its CPU: this run's timing says as much about "
                 "the machine as about the swarm" if m["steal_pct"] >= STEAL_WARN_PCT else ""))


class RunRefused(ValueError):
    """The run cannot start (bad options, scenario or controller): nothing was started."""


def run_config(args: argparse.Namespace) -> RunConfig:
    """The run's configuration from the parsed command line (every dest is a RunConfig field,
    the disturbances apart); ConfigError naming the field."""
    return RunConfig.from_fields({**vars(args), "disturbances": disturbance_overrides(args)})


@dataclass
class RunPlan:
    """A checked run, not started: its configuration, the scenario with its overrides, the run
    directory, the launcher (bridge/swarm/launcher.py), and the vehicles of this host (None: all)."""

    config: RunConfig
    scenario: Scenario
    out: Path
    swarm: Swarm
    vehicles: list[int] | None
    lock: RunDirLock  # this launcher's hold on ``out`` (bridge/swarm/run_lock.py), released by finish_run

    @property
    def overrides(self) -> dict:
        return self.config.overrides()


def plan_run(config: RunConfig) -> RunPlan:
    """Check the run against its scenario and build the launcher; raises RunRefused."""
    try:
        s = apply_overrides(load_scenario(config.scenario), config.overrides())
    except ScenarioError as exc:
        raise RunRefused(str(exc)) from None
    if s.profile_name == "ideal":
        raise RunRefused("the ideal profile asks for thrusts beyond MAVLink's normalized range; "
                         "use --profile realistic (or `formation simulate` for the ideal one)")
    out = Path(config.out_dir or f"runs/{s.name}-{time.strftime('%Y%m%d-%H%M%S')}")
    try:
        vehicles = parse_vehicles(config.vehicles, s) if config.vehicles else None
    except ValueError as exc:
        raise RunRefused(str(exc)) from None
    try:  # before anything is written there
        lock = RunDirLock(out)
    except RunDirInUse as exc:
        raise RunRefused(str(exc)) from None
    except OSError as exc:
        raise RunRefused(f"run directory {out}: {exc}") from None
    try:
        key_dir = Path(config.key_dir) if config.key_dir else out / "keys"
        keys = signing_keys(s, vehicles, key_dir) if config.signing else {}
    except (OSError, ValueError) as exc:
        lock.discard()
        raise RunRefused(str(exc)) from None
    swarm = Swarm(config, s, out_dir=out, vehicles=vehicles, signing_keys={k: str(p) for k, p in keys.items()})
    return RunPlan(config, s, out, swarm, vehicles, lock)


def preflight(s: Scenario) -> None:
    """Before anything starts: every controller is built and takes the reference simulator's
    first steps, which also compiles (or loads from numba's cache) the kernels every child will
    run, here, once (7 children compiling at once on a new machine would take a while). A
    controller that cannot be built, raises or returns something wrong in those steps refuses
    the run (RunRefused, naming the vehicle, the step and the traceback)."""
    try:
        load_swarm_kernels(s)
    except (ControllerError, ScenarioError) as exc:
        raise RunRefused(f"refused before start: {exc}") from None


def finish_run(plan: RunPlan, status: str, code: int, wall_s: float, plot: bool = False,
               err=sys.stderr) -> tuple[object, dict | None, int]:
    """After the swarm stopped: run.json's exit status, the report (summary.json); then the run
    directory is released. Returns (record, summary, code); summary None for a host that ran
    part of the swarm or no report."""
    try:
        return _finish_run(plan, status, code, wall_s, plot, err)
    finally:
        plan.lock.release()


def _finish_run(plan: RunPlan, status: str, code: int, wall_s: float, plot: bool, err) -> tuple[object, dict | None, int]:
    swarm, out, s = plan.swarm, plan.out, plan.scenario
    if swarm.run_json.written:
        swarm.run_json.update(exit=status, wall_s=wall_s, pids=swarm.pids(), failures=swarm.failures,
                              processes_left=swarm.processes_left(),
                              machine=shares_pct(swarm.cpu_ticks_at_go, cpu_ticks()))
    if plan.vehicles is not None and set(plan.vehicles) != set(s.labels):
        print(f"this host ran vehicles {','.join(map(str, plan.vehicles))} of {len(s.labels)}: "
              f"`formation report {out} <the other hosts' run directories>` merges them into one report", file=err)
        return None, None, code
    try:
        record, summary = build_summary(out, wall_s)
    except (OSError, ValueError, KeyError) as exc:
        print(f"formation run: no report ({exc})", file=err)
        return None, None, code or 1
    write_json(out / "summary.json", summary)
    if plot:
        from bridge.runs.plots import write_plots
        summary["plots"] = [str(p) for p in write_plots(record, out)]
    return record, summary, code


def run(args: argparse.Namespace) -> int:
    try:
        plan = plan_run(run_config(args))
    except (RunRefused, ConfigError) as exc:
        print(f"formation run: {exc}", file=sys.stderr)
        return 2
    s, out, swarm = plan.scenario, plan.out, plan.swarm
    try:
        preflight(s)
    except RunRefused as exc:
        plan.lock.discard()
        print(f"formation run: {exc}", file=sys.stderr)
        return 2
    interrupted = {"flag": False}

    def on_sigint(_sig, _frame):
        if interrupted["flag"]:  # a second Ctrl-C must not break into swarm.stop()
            return
        interrupted["flag"] = True
        raise KeyboardInterrupt

    signal.signal(signal.SIGINT, on_sigint)
    signal.signal(signal.SIGTERM, on_sigint)
    t0 = time.monotonic()
    status, code = "completed", 0
    err = sys.stderr
    try:
        swarm.start()
        n_proc = len(swarm.children)
        print(f"swarm up: {n_proc} processes (PIDs {' '.join(map(str, swarm.pids()))}), run directory {out}", file=err)
        if swarm.gcs_port is not None and plan.config.gcs == "default":
            print(f"ground station: QGroundControl or `mavproxy.py --master=udpin:127.0.0.1:{swarm.gcs_port}` "
                  f"(MAVSDK: udpin://0.0.0.0:{swarm.gcs_port}); system ids "
                  f"{', '.join(str(k + 1) for k in s.labels if not (k == 0 and s.leader_kind == 'virtual'))}", file=err)
        swarm.go(epoch=plan.config.epoch_unix_s)
        tty = err.isatty()

        def progress(k, n):
            if tty:
                pct = int(100 * k / max(n, 1))
                err.write(f"\r  {'lockstep' if plan.config.lockstep else 'real time'} [{'#' * (pct // 4):<25}] {pct:3d}%")
                err.flush()
        swarm.wait(progress)
        if tty:
            err.write("\n")
        if swarm.failures:
            status, code = "completed, with failed processes", 3
    except KeyboardInterrupt:
        status, code = "interrupted", 130
        print("\ninterrupted: stopping every process", file=err)
    except LaunchError as exc:
        status, code = f"failed: {exc}", 1
        print(f"formation run: {exc}", file=err)
    finally:
        swarm.stop()
        signal.signal(signal.SIGINT, signal.SIG_DFL)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
    record, summary, code = finish_run(plan, status, code, time.monotonic() - t0, plan.config.plot, err)
    if summary is not None:
        print_summary(summary, plan.config.json)
    return code
