"""JSON has no NaN or infinity: such numbers are written as null."""

from __future__ import annotations

import math

__all__ = ['json_number']


def json_number(v: float) -> float | None:
    """``v`` as a float, or None when it is NaN or infinite."""
    return float(v) if math.isfinite(v) else None
