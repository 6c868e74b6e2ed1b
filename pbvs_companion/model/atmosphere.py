"""The ICAO standard atmosphere (troposphere), for barometric altitude (docs/estimation.md, height)."""

from __future__ import annotations

import math

SEA_LEVEL_PRESSURE_PA = 101_325.0
SEA_LEVEL_TEMPERATURE_K = 288.15
LAPSE_RATE_K_M = 0.0065
GRAVITY_M_S2 = 9.80665
GAS_CONSTANT_J_KG_K = 287.05287
_EXPONENT = GRAVITY_M_S2 / (GAS_CONSTANT_J_KG_K * LAPSE_RATE_K_M)  # about 5.2559


def pressure_altitude_m(pressure_pa: float, reference_pressure_pa: float = SEA_LEVEL_PRESSURE_PA) -> float:
    """ISA altitude (m) of ``pressure_pa`` above the level where the pressure is ``reference_pressure_pa``."""
    if pressure_pa <= 0.0 or reference_pressure_pa <= 0.0:
        raise ValueError("pressures must be positive")
    return SEA_LEVEL_TEMPERATURE_K / LAPSE_RATE_K_M * (1.0 - (pressure_pa / reference_pressure_pa) ** (1.0 / _EXPONENT))


def altitude_pressure_pa(altitude_m: float, reference_pressure_pa: float = SEA_LEVEL_PRESSURE_PA) -> float:
    """Inverse of :func:`pressure_altitude_m`."""
    ratio = 1.0 - LAPSE_RATE_K_M * altitude_m / SEA_LEVEL_TEMPERATURE_K
    if ratio <= 0.0:
        raise ValueError("altitude beyond the ISA troposphere model")
    return reference_pressure_pa * math.pow(ratio, _EXPONENT)
