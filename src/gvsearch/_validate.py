"""The one number check behind every parameter: a clear error naming what is wrong."""

from __future__ import annotations

import math
from typing import Literal


def check_number(
    name: str, value: object, *, sign: Literal["positive", "non-negative"] | None = None
) -> float:
    """``value`` as a finite float, or ValueError naming ``name`` and the value.

    Parameters
    ----------
    name : str
        How the error message calls the parameter.
    value : object
    sign : {"positive", "non-negative"}, optional
        Also require ``value > 0`` or ``value >= 0``.
    """
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise ValueError(f"{name} must be finite, got {value!r}")
    if (sign == "positive" and v <= 0) or (sign == "non-negative" and v < 0):
        raise ValueError(f"{name} must be {sign}, got {value!r}")
    return v
