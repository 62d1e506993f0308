"""The process shells' garbage-collector set-up: what start-up built is frozen before flight.

A full (generation 2) collection walks every tracked object, and after the imports (numpy,
numba's compiled kernels, Zenoh, pymavlink) an agent or autopilot holds very many of them. The
swarm's processes start together and allocate alike, so they collect together, and on a small
machine that can stall the whole swarm for several real-time steps (docs/results/heap.md).
``gc.freeze()`` moves what start-up made to a generation no collection visits (CPython's
advice for long-running services); what the run allocates is still collected as before.
"""
from __future__ import annotations

import gc


def freeze_startup_heap() -> None:
    """Collect once, then freeze every surviving object (call when set-up is done, before the
    first step)."""
    gc.collect()
    gc.freeze()
