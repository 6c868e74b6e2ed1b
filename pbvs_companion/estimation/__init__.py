"""Pure estimators: camera attitude, height above the landmark, per-frame fix and position filter.

Nothing here does I/O or reads the clock; every input carries its host monotonic ``t_ns``.
"""
