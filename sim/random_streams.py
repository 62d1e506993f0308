"""Seeded random numbers that are a function of (seed, vehicle, stream, sample index) alone.

The disturbances (turbulence, sensor noise) must give the same numbers in the reference
simulator and in an autopilot process, however often telemetry is asked for and whatever the
wall clock does. So nothing here draws "the next" number on request: sample j of a stream is
row j of a table of standard normals, made in blocks of ``BLOCK`` rows, block b by its own
``numpy.random.Generator`` seeded with ``SeedSequence(seed, spawn_key=(label, stream, b))``.
Asking for a row any number of times, or skipping rows, changes nothing.
"""
from __future__ import annotations

import numpy as np

BLOCK = 256  # rows per generator
# Stream ids (the second spawn-key entry): one per use, so that switching one disturbance on
# leaves the others' numbers as they were.
STREAM_TURBULENCE = 1
STREAM_TURBULENCE_INITIAL = 2
STREAM_SENSOR = 3
STREAM_PERTURBATION = 4  # a Monte Carlo run's perturbed initial state (sim/perturbation.py)


def check_seed(seed: int) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


def block_generator(seed: int, label: int, stream: int, block: int) -> np.random.Generator:
    """The generator of one block of one vehicle's stream (derived, never global)."""
    return np.random.Generator(np.random.PCG64(np.random.SeedSequence(check_seed(seed),
                                                                      spawn_key=(int(label), int(stream), int(block)))))


class NormalTable:
    """Row j (``width`` standard normals) of one vehicle's stream, for any j >= 0.

    Keeps the last block it made; rows are read-only views into it.
    """

    def __init__(self, seed: int, label: int, stream: int, width: int) -> None:
        if width < 1:
            raise ValueError("width must be at least 1")
        self.seed, self.label, self.stream, self.width = check_seed(seed), int(label), int(stream), int(width)
        self._block = -1
        self._rows = np.empty((0, width))

    def block(self, b: int) -> np.ndarray:
        """Rows b*BLOCK .. (b+1)*BLOCK - 1, shape (BLOCK, width), read-only."""
        if b < 0:
            raise ValueError(f"no block {b}: sample indices start at 0")
        if b != self._block:
            rows = block_generator(self.seed, self.label, self.stream, b).standard_normal((BLOCK, self.width))
            rows.setflags(write=False)
            self._rows, self._block = rows, b
        return self._rows

    def row(self, j: int) -> np.ndarray:
        return self.block(j // BLOCK)[j % BLOCK]
