"""Flight-controller link: MAVLink 2 codec, transports, GNSS monitor, output encoders."""

from __future__ import annotations

from pbvs_companion.fc.encoders import GeoOrigin
from pbvs_companion.fc.link import Autopilot, FcHealth, FcLink, LinkState
from pbvs_companion.fc.monitor import GnssMonitor, GnssTransition, ShadowStats, ShadowSummary

__all__ = [
    "Autopilot",
    "FcHealth",
    "FcLink",
    "GeoOrigin",
    "GnssMonitor",
    "GnssTransition",
    "LinkState",
    "ShadowStats",
    "ShadowSummary",
]
