"""The flight recorder: every sample, detection, fix, FC message and transition, with timestamps.

Format (docs/replay.md): a gzip stream of JSON lines. The first line is a header
``{"kind": "header", "format": "pbvs-record", "version": 1, "wall_ns": ..., ...}`` (``wall_ns``: UTC
at the start, for the WMM epoch; ``config``: the daemon config, TOML text from ``run`` or a table
from ``sim``); every other line is one record ``{"kind": KIND, "t_ns": ..., ...fields}`` where
KIND names a message class of :mod:`pbvs_companion.messages` (``ImuSample``, ``GnssReport``,
``Detection``, ``Fix``...) or an event (``status``, ``transition``, ``fc_tx``, ``frame``, and
from the simulator ``truth``: ``north_m``/``east_m``/``down_m`` of the body from landmark 0 and
``vel_north_m_s``/``vel_east_m_s``, at 20 Hz and at each detection).
Records are in the order the daemon handled them, which is what ``pbvs-companion replay``
re-runs. Frames are optional, decimated, JPEG, base64.
gzip is flushed at least once a second, so a recording cut by a power loss is readable up to
its last flush, and closed cleanly on stop. Writing stops (with a ``truncated`` record) at the
size cap rather than filling the disk.
"""

from __future__ import annotations

import base64
import dataclasses
import gzip
import io
import json
import logging
import math
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pbvs_companion import clock, messages
from pbvs_companion.daemon.status import json_safe

_LOGGER = logging.getLogger(__name__)
FORMAT_NAME = "pbvs-record"
FORMAT_VERSION = 1
_FLUSH_INTERVAL_NS = 1_000_000_000
# zlib holds compressed output back; flushing after this much input bounds how far the file can
# overshoot its cap before the recorder sees it.
FLUSH_EVERY_BYTES = 64 * 1024
_MESSAGE_TYPES = {
    cls.__name__: cls
    for cls in vars(messages).values()
    if isinstance(cls, type) and dataclasses.is_dataclass(cls) and cls.__module__ == messages.__name__
}


class Recorder:
    """Append records to a gzip JSON-lines file, capped at ``max_bytes`` of compressed output."""

    def __init__(self, path: Path, *, max_bytes: int, metadata: dict[str, Any] | None = None) -> None:
        self.path = path
        self.max_bytes = max_bytes
        path.parent.mkdir(parents=True, exist_ok=True)
        self._raw = open(path, "wb")  # noqa: SIM115 - lives as long as the recorder
        self._gzip = gzip.GzipFile(fileobj=self._raw, mode="wb", compresslevel=6)
        self._text = io.TextIOWrapper(self._gzip, encoding="utf-8", newline="\n", write_through=True)
        self._last_flush_ns = clock.monotonic_ns()
        self._unflushed_bytes = 0
        self.records = 0
        self.truncated = False
        header = {"kind": "header", "format": FORMAT_NAME, "version": FORMAT_VERSION, "wall_ns": clock.wall_ns()}
        self._write({**header, **(metadata or {})})

    def record(self, message: Any) -> None:
        """Record one message dataclass from pbvs_companion.messages."""
        fields = {f.name: getattr(message, f.name) for f in dataclasses.fields(message)}
        self.event(type(message).__name__, **fields)

    def event(self, kind: str, **fields: Any) -> None:
        """Record a named event; ``t_ns`` defaults to now."""
        if self.truncated or self._text.closed:
            return
        fields.setdefault("t_ns", clock.monotonic_ns())
        self._write({"kind": kind, **fields})

    def frame(self, t_ns: int, jpeg: bytes) -> None:
        self.event("frame", t_ns=t_ns, jpeg_b64=base64.b64encode(jpeg).decode("ascii"))

    def _write(self, record: dict[str, Any]) -> None:
        if self._raw.tell() >= self.max_bytes:
            self.truncated = True
            self._text.write(json.dumps({"kind": "truncated", "t_ns": clock.monotonic_ns()}) + "\n")
            self.flush()
            _LOGGER.warning("recorder: %s reached its %d byte cap; recording stopped", self.path, self.max_bytes)
            return
        line = json.dumps(json_safe(record), separators=(",", ":"), default=_default) + "\n"
        self._text.write(line)
        self.records += 1
        self._unflushed_bytes += len(line)
        now = clock.monotonic_ns()
        if now - self._last_flush_ns >= _FLUSH_INTERVAL_NS or self._unflushed_bytes >= FLUSH_EVERY_BYTES:
            self.flush()
            self._last_flush_ns = now

    def flush(self) -> None:
        if not self._text.closed:
            self._text.flush()
            self._gzip.flush(gzip.zlib.Z_SYNC_FLUSH)  # type: ignore[attr-defined]
            self._raw.flush()
            self._unflushed_bytes = 0

    def close(self) -> None:
        if not self._text.closed:
            self._text.close()  # closes the gzip stream (writes its trailer) and the file
            self._raw.close()


def _default(value: Any) -> Any:
    if hasattr(value, "tolist"):
        return value.tolist()
    return str(value)


def read_records(path: Path) -> Iterator[dict[str, Any]]:
    """Yield the records of a recording, stopping quietly at a cut-off end."""
    with gzip.open(path, "rt", encoding="utf-8") as handle:
        try:
            for line in handle:
                if line.endswith("\n"):
                    yield json.loads(line)
        except (EOFError, gzip.BadGzipFile):
            return


def to_message(record: dict[str, Any]) -> Any | None:
    """The pbvs_companion.messages dataclass a record holds, or None for other events."""
    cls = _MESSAGE_TYPES.get(record.get("kind", ""))
    if cls is None:
        return None
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in record and f.default is not dataclasses.MISSING:
            continue
        value = record.get(f.name)
        if value is None and str(f.type) == "float":
            value = math.nan  # JSON has no NaN: the recorder wrote it as null
        if isinstance(value, list):
            value = tuple(tuple(v) if isinstance(v, list) else v for v in value)
        kwargs[f.name] = value
    return cls(**kwargs)
