"""Everything that stands in for hardware or flight: scenarios, vehicle truth, noise, GNSS, the
gimbal emulator and its sensors, the autopilot test peer, the renderer, test fixtures, the runner.

Flight code never imports this package (tests/unit/test_architecture.py); see docs/simulator.md.
"""
