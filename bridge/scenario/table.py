"""A checked TOML table: typed reads that raise ``ScenarioError`` naming the field
(``followers[2].position_m``), and ``done`` to refuse the keys nobody read."""
from __future__ import annotations

import math

import numpy as np

from sim.scenario import ScenarioError


class Table:
    """Reads one TOML table; every key must be read once, or done() names the unknown ones."""

    def __init__(self, data, path: str) -> None:
        if not isinstance(data, dict):
            raise ScenarioError(f"{path or 'scenario'} must be a table, got {type(data).__name__}")
        self.data, self.path, self.used = data, path, set()

    def name_of(self, key: str) -> str:
        return f"{self.path}.{key}" if self.path else key

    def has(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, default=...):
        self.used.add(key)
        if key not in self.data:
            if default is ...:
                raise ScenarioError(f"{self.name_of(key)} is missing")
            return default
        return self.data[key]

    def number(self, key: str, default=..., *, positive=False, nonnegative=False) -> float:
        v = self.raw(key, default)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise ScenarioError(f"{self.name_of(key)} must be a number, got {v!r}")
        v = float(v)
        if not math.isfinite(v):
            raise ScenarioError(f"{self.name_of(key)} must be finite, got {v}")
        if positive and v <= 0:
            raise ScenarioError(f"{self.name_of(key)} must be positive, got {v}")
        if nonnegative and v < 0:
            raise ScenarioError(f"{self.name_of(key)} must not be negative, got {v}")
        return v

    def string(self, key: str, default=..., choices=None) -> str:
        v = self.raw(key, default)
        if not isinstance(v, str):
            raise ScenarioError(f"{self.name_of(key)} must be a string, got {v!r}")
        if choices is not None and v not in choices:
            raise ScenarioError(f"{self.name_of(key)} must be one of {sorted(choices)}, got {v!r}")
        return v

    def boolean(self, key: str, default=...) -> bool:
        v = self.raw(key, default)
        if not isinstance(v, bool):
            raise ScenarioError(f"{self.name_of(key)} must be true or false, got {v!r}")
        return v

    def vector(self, key: str, n: int = 3, default=...) -> np.ndarray:
        v = self.raw(key, default)
        if not isinstance(v, (list, tuple)) or len(v) != n:
            raise ScenarioError(f"{self.name_of(key)} must be a list of {n} numbers, got {v!r}")
        if any(isinstance(c, bool) or not isinstance(c, (int, float)) or not math.isfinite(c) for c in v):
            raise ScenarioError(f"{self.name_of(key)} must hold {n} finite numbers, got {v!r}")
        return np.array(v, dtype=float)

    def table(self, key: str, default=...) -> "Table":
        return Table(self.raw(key, default if default is ... else {}), self.name_of(key))

    def done(self) -> None:
        unknown = sorted(set(self.data) - self.used)
        if unknown:
            raise ScenarioError(f"unknown key(s) {', '.join(self.name_of(k) for k in unknown)}")
