"""Argument checks shared by the agent's modules: a bad value is a ``ValueError`` that names it
and says what is allowed."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["checked_int", "is_real"]


def is_real(value: Any) -> bool:
    """Whether ``value`` is a finite int or float, not a bool (GCG's float arguments)."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def checked_int(
    name: str, value: Any, low: int, high: tuple[str, int] | None = None, note: str = ""
) -> int:
    """``value`` as an ``int``, or a ``ValueError`` naming ``name`` and what is allowed: an
    integer (not a bool) >= ``low`` and, with ``high = (its name, its value)``, <= that value;
    ``note`` is appended to the message."""
    allowed = (
        f"an integer >= {low}" if high is None else f"an integer in [{low}, {high[0]} = {high[1]}]"
    )
    in_range = (
        isinstance(value, (int, np.integer)) and value >= low and (high is None or value <= high[1])
    )
    if isinstance(value, bool) or not in_range:
        raise ValueError(f"{name} = {value!r} is not allowed: must be {allowed}{note}")
    return int(value)
