"""The exact decay of (14) over a run of steps, compiled: ``decay_plan_rates`` gives, for steps
m = 0 .. M, the mean rates ``finite_time_decay_plan`` (agents/finite_time.py) gives one by one,
bit for bit, with far fewer powers: |x|^(1 - alpha) is taken once, the start of step 0 is |x|
itself, the end of each step is the start of the next (the same expression, so the same float),
and none is taken once (14) has settled (a settled axis costs one power a step). The pipelined
exchange's sources (agents/observer.py ``pipelined_rates``) need all of them every step.
"""
from __future__ import annotations

from agents.jit import kernel


@kernel
def decay_plan_rates(x, eta, alpha, dt_s, out):
    """out[m] = finite_time_decay_plan(x, eta, alpha, dt_s, m) for every m < len(out)."""
    n = out.shape[0]
    if x == 0.0:
        for m in range(n):
            out[m] = 0.0
        return
    a = 1.0 - alpha
    p = abs(x) ** a
    r0 = abs(x)  # |x(0)|: x itself
    for m in range(n):
        left = max(p - a * eta * (m + 1) * dt_s, 0.0)
        r1 = left ** (1.0 / a) if left > 0.0 else 0.0  # settled within the step: 0 ** (1 / a) is 0
        out[m] = (r1 - r0) / dt_s if x > 0.0 else (r0 - r1) / dt_s  # sgn(x) (|x(t1)| - |x(t0)|) / dt
        if r1 == 0.0:  # settled: every later step's rate is (0 - 0) / dt, +0.0
            for q in range(m + 1, n):
                out[q] = 0.0
            return
        r0 = r1
