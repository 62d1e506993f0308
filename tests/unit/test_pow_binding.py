"""agents/jit.py binds the pow of compiled code to glibc's core, the function its errno wrapper
calls: every power must be the float Python's ** gives (the kernels are held bit for bit to
their interpreted twins), and the binding must be in place once a kernel exists."""
from __future__ import annotations

import math

import llvmlite.binding
import numpy as np
import pytest

from agents.jit import bind_pow, kernel, pow_core_address


@kernel
def _powers(xs, b):
    out = np.empty_like(xs)
    for i in range(xs.shape[0]):
        out[i] = xs[i] ** b
    return out


needs_core = pytest.mark.skipif(pow_core_address() is None, reason="the C library is not glibc: numba's pow binding stays")


@needs_core
def test_compiled_pow_is_bound_to_the_core():
    assert bind_pow()
    _powers(np.ones(1), 0.5)
    assert llvmlite.binding.address_of_symbol("pow") == pow_core_address()


def test_compiled_powers_are_pythons():
    """The laws' exponents (alpha, 2 alpha / (1 + alpha), the differentiator's, 1 / (1 - alpha)) over
    the floats they meet and the edge ones, within the range where Python's ** does not overflow."""
    rng = np.random.default_rng(7)
    for b in (0.7, 2.0 * 0.7 / 1.7, 0.9 / 1.2, 0.9 / 1.1, 0.9, 0.5, 1.0 / 0.3, 1.0 / 0.1):
        decades = 300.0 / max(b, 1.0)
        xs = np.concatenate([10.0 ** rng.uniform(-decades, decades, 3000), rng.uniform(0.0, 4.0, 3000),
                             [0.0, 5e-324, 2.2250738585072014e-308, 1.0, math.nan] + ([math.inf] if b < 1.0 else [])])
        got = _powers(xs, b)
        expected = np.array([x ** b for x in xs.tolist()])
        assert np.array_equal(got, expected, equal_nan=True), b
