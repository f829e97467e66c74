"""Checks of config and env fields: each raises a ValueError naming the field and the allowed range."""

from __future__ import annotations

import math

import numpy as np


def is_int_at_least(value, low: int) -> bool:
    """``value`` is an integer (not a bool) >= ``low``."""
    return not isinstance(value, bool) and isinstance(value, (int, np.integer)) and value >= low


def check_int(cfg, name: str, low: int, high: int | None = None) -> None:
    value = getattr(cfg, name)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low or (high is not None and value > high):
        allowed = f"an integer >= {low}" if high is None else f"an integer in [{low}, {high}]"
        raise ValueError(f"{name}={value!r} is invalid; allowed: {allowed}")


def check_float(cfg, name: str, low: float, high: float, low_open: bool = False, high_open: bool = False) -> None:
    value = getattr(cfg, name)
    ok = isinstance(value, (int, float, np.floating)) and not isinstance(value, bool) and math.isfinite(value)
    if ok:
        ok = (value > low if low_open else value >= low) and (value < high if high_open else value <= high)
    if not ok:
        interval = f"{'(' if low_open else '['}{low}, {high}{')' if high_open else ']'}"
        raise ValueError(f"{name}={value!r} is invalid; allowed: a finite number in {interval}")


def check_choice(cfg, name: str, choices: tuple[str, ...]) -> None:
    value = getattr(cfg, name)
    if value not in choices:
        raise ValueError(f"{name}={value!r} is invalid; allowed: {', '.join(map(repr, choices))}")


def check_bool(cfg, name: str) -> None:
    value = getattr(cfg, name)
    if not isinstance(value, bool):
        raise ValueError(f"{name}={value!r} is invalid; allowed: True or False")
