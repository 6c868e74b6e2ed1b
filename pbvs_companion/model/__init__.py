"""The pure PBVS model: geodesy, rotations, camera geometry, line of sight, uncertainty (docs/model.md).

Nothing here does I/O or imports asyncio, serial, cv2 or MAVLink; time and ``dt`` are passed in.
"""
