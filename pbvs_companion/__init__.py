"""pbvs-companion: GNSS-denied positioning from a gimbal camera locked on a surveyed landmark."""

from __future__ import annotations

__version__ = "0.1.0"
