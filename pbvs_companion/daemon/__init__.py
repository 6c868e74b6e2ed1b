"""The supervised asyncio daemon: wiring, frame sources, status, recorder, systemd integration."""
