"""The compiled kernels: what ``load_kernels`` loads is what the processes then call.

numba compiles one specialisation per combination of argument types (a read-only view and a
fresh array are two). A process that loads one before its clock starts and then calls the
kernel with other types compiles (or loads) again mid-run: in real time that stalls every
agent at its first step. These tests drive the cores with the argument types the
agent and autopilot processes pass, after ``load_kernels``, and check that no kernel gained a
specialisation. Run in a fresh interpreter, so that nothing else has warmed the kernels.
"""
from __future__ import annotations

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import numpy as np
    from agents.finite_time import decay_rate_scalar, sig_scalar
    from agents.follower_kernel import commanded_acceleration_xyz, outer_step_kernel
    from agents.observer import consensus_rate_xyz
    from agents.position import position_command_xyz
    from agents.thrust_attitude import desired_thrust_attitude_xyz, limit_command_xyz
    from bridge.nodes.agent import build_core
    from bridge.cli.autopilot import build_core as build_autopilot
    from bridge.bus.wire import decode_estimate, encode_estimate
    from bridge.scenario.reader import load_scenario
    from sim.inner_kernel import advance_kernel
    from sim.reference import load_kernels

    KERNELS = (advance_kernel, outer_step_kernel, consensus_rate_xyz, position_command_xyz, limit_command_xyz,
               desired_thrust_attitude_xyz, commanded_acceleration_xyz, decay_rate_scalar, sig_scalar)
    s = load_scenario("paper").with_overrides(profile="realistic", leader_kind="{leader}")
    load_kernels(s)
    loaded = {{k.__name__: len(k.signatures) for k in KERNELS}}
    assert loaded["advance_kernel"] >= 1 and loaded["outer_step_kernel"] >= 1, loaded

    # As an agent: telemetry tuples of floats in, neighbours' messages off the wire (no row
    # cached) and the core's own messages, as bridge/nodes/agent.py passes them.
    cores = {{k: build_core(s, k) for k in s.labels}}
    leader = cores[0]
    t = 0.0
    inbox = {{0: leader.message(-1, 0.0) if s.leader_kind == "virtual" else
              leader.step(-1, 0.0, np.array((0.0, 5.0, 0.0)), np.array((1.0, 0.0, 1.0)), 0.0).message}}
    for f in s.followers:
        msg = cores[f.label].initial_message(0.0, tuple(f.initial.p_enu_m.tolist()), tuple(f.initial.v_enu_mps.tolist()))
        inbox[f.label] = decode_estimate(encode_estimate(msg), f.label)
    for k in range(3):
        t = k * 0.004
        out = {{}}
        for f in s.followers:
            p, v = tuple(f.initial.p_enu_m.tolist()), tuple(f.initial.v_enu_mps.tolist())
            res = cores[f.label].step(k, t, np.array(p), np.array(v), inbox, float(f.initial.att_rad[1]))
            out[f.label] = res.message if k % 2 else decode_estimate(encode_estimate(res.message), f.label)
        out[0] = (leader.message(k, t) if s.leader_kind == "virtual" else
                  leader.step(k, t, np.array((0.0, 5.0, 0.0)), np.array((1.0, 0.0, 1.0)), 0.0).message)
        inbox = out
    # As an autopilot: its core steps its inner loop.
    ap = build_autopilot(s, 1, lockstep=True)
    ap.inner.set_attitude_target((0.1, 0.2, 0.0), 9.8)
    ap.inner.advance(4)
    after = {{k.__name__: len(k.signatures) for k in KERNELS}}
    assert after == loaded, (loaded, after)
    print("OK", after)
""")


def _run(leader: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", SCRIPT.format(leader=leader)], capture_output=True, text=True,
                          timeout=300)


def test_processes_call_only_the_specialisations_load_kernels_loads():
    proc = _run("virtual")
    assert proc.returncode == 0 and "OK" in proc.stdout, proc.stderr[-3000:]


def test_a_vehicle_leader_also_calls_only_what_load_kernels_loads():
    proc = _run("vehicle")
    assert proc.returncode == 0 and "OK" in proc.stdout, proc.stderr[-3000:]
