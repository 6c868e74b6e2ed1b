"""The simulator: everything that stands in for hardware or flight (docs/simulator.md).

Scenarios, vehicle truth, noise, GNSS, the gimbal emulator and its sensors, the autopilot test
peer, the renderer and the rendered camera, the virtual clock and the test fixtures. Flight code
never imports this package (docs/architecture.md).
"""
