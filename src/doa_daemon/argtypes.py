"""argparse value types for the command line: numbers that must make sense.

Each rejects what the configuration would reject for the same quantity (zero,
negative, NaN, infinite) with a message naming the value, so a bad option fails
as clearly as a bad configuration key.
"""

from __future__ import annotations

import argparse
import math

__all__ = ["factor_at_least_one", "non_negative_float", "positive_float", "positive_int"]


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text} is not a finite number")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0."""
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text} is not > 0")
    return value


def non_negative_float(text: str) -> float:
    """A finite number >= 0."""
    value = _number(text)
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"{text} is not >= 0")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{value} must be at least 1")
    return value


def factor_at_least_one(text: str) -> float:
    """A finite factor >= 1 (how many times slower, say)."""
    value = _number(text)
    if not value >= 1.0:
        raise argparse.ArgumentTypeError(f"{text} must be a finite number >= 1")
    return value
