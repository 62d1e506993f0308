"""Shared test settings.

Hypothesis's per-example deadline (200 ms) measures wall time, which a loaded 2-core CI
machine (every integration test starts real processes) can exceed for reasons that have
nothing to do with the code under test: the deadline is off; every assertion stands.
"""
from hypothesis import settings

settings.register_profile("formation", deadline=None)
settings.load_profile("formation")
