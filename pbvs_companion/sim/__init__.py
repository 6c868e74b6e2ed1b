"""The built-in simulator: scenarios, vehicle truth, noise, GNSS, the report and its plot.

The modules here are pure and deterministic by seed: they never read a clock and never do I/O
except :func:`pbvs_companion.sim.scenario.load_scenario` (reads a TOML file) and
:func:`pbvs_companion.sim.plot.plot_run` (writes a PNG).
"""
