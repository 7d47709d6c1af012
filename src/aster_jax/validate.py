"""Checks shared by the configuration dataclasses: each group validates its own fields in
``__post_init__`` and raises ``ConfigError`` naming the field; ``config.py`` prefixes the
group's path (``env.reward.r_bound: must be ...``)."""

from __future__ import annotations

import math

import numpy as np


class ConfigError(ValueError):
    """An invalid configuration value; ``field`` is its dotted name."""

    def __init__(self, field: str, message: str):
        self.field, self.message = field, message
        super().__init__(f"{field}: {message}")

    def within(self, prefix: str) -> "ConfigError":
        """The same error with ``prefix.`` before the field name."""
        return ConfigError(f"{prefix}.{self.field}" if prefix else self.field, self.message)


def check(ok: bool, field: str, message: str, value) -> None:
    """Raise ``ConfigError(field, "message, got value")`` unless ``ok``."""
    if not ok:
        raise ConfigError(field, f"{message}, got {value!r}")


def finite_number(x) -> bool:
    """A real, finite number (not a bool)."""
    return isinstance(x, (int, float, np.floating, np.integer)) and not isinstance(x, bool) and math.isfinite(x)


def vector(v, n: int, positive: bool = False) -> bool:
    """A tuple of ``n`` finite numbers (all > 0 with ``positive``)."""
    return (isinstance(v, tuple) and len(v) == n and all(finite_number(x) for x in v)
            and (not positive or all(x > 0 for x in v)))


def floats(v) -> tuple:
    """A list or array as a tuple of floats (JSON and command lines give lists); else ``v``."""
    if isinstance(v, (list, np.ndarray)):
        try:
            return tuple(float(x) for x in v)
        except (TypeError, ValueError):
            return tuple(v)
    return v
