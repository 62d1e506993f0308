"""The process shells' garbage-collector set-up: what start-up built is frozen before flight.

A full (generation 2) collection walks every tracked object. After the imports (numpy, numba's
compiled kernels, Zenoh, pymavlink) an agent or autopilot holds about 110 000 of them, and a
full collection takes 20-100 ms; the swarm's processes start together and allocate alike, so
they collect together (measured with ``gc.callbacks`` in a real-time `paper` run: 40-100 ms
full collections in every agent within 10 ms of each other), and on 2 cores that can stall the
whole swarm for many real-time steps. After the freeze a full collection takes 0.1-0.3 ms.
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
