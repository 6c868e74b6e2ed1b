"""The one range check behind every link boundary (fc/inbound.py, gimbal/inbound.py); see docs/faults.md.

A boundary module holds a table ``RANGES``: for each kind of message, the fields it reads with
their physical limits. A value that fails gets a reason ``"<kind>.<field>: non-finite"`` or
``"...: out of range"``, the result every boundary returns (None: the value may be used).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

NON_FINITE = "non-finite"
OUT_OF_RANGE = "out of range"


def range_reason(label: str, value: float | Sequence[float], low: float, high: float) -> str | None:
    """Why ``value`` (a number, or each axis of a vector) cannot be, or None if it is within [low, high]."""
    values = value if type(value) is tuple else tuple(value) if isinstance(value, Sequence) else (value,)
    # Every sample of every link passes here: the common case (all finite, all in range) in one loop.
    for v in values:
        if not (low <= v <= high and math.isfinite(v)):
            break
    else:
        return None
    if not all(math.isfinite(v) for v in values):
        return f"{label}: {NON_FINITE}"
    if not all(low <= v <= high for v in values):
        return f"{label}: {OUT_OF_RANGE}"
    return None
