"""Small validators shared by the value objects of mission/ (each raises the caller's error class)."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

__all__ = ["check_count", "check_fields"]


def check_fields(obj: object, names: Iterable[str], error: type[Exception], *, positive: bool) -> None:
    """Raise ``error`` naming the first field of ``obj`` that is not finite and > 0 (or >= 0)."""
    for name in names:
        value = getattr(obj, name)
        if not (np.isfinite(value) and (value > 0 if positive else value >= 0)):
            what = "positive" if positive else "non-negative"
            raise error(f"{name} must be {what} and finite, got {value!r}")


def check_count(name: str, value: object, error: type[Exception]) -> None:
    """Raise ``error`` unless ``value`` is a non-negative integer (bool excluded)."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < 0:
        raise error(f"{name} must be a non-negative integer, got {value!r}")
