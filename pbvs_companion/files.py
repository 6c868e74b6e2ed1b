"""Files given by the user: read with a size cap, written only where a file can be written.

Every input file is read through :func:`read_bounded` (a regular file under ``max_bytes``: not
``/dev/zero`` or a FIFO), every output path checked by :func:`check_output_path` before the work
starts; both raise :class:`FileError` naming the path (docs/faults.md).
"""

from __future__ import annotations

import contextlib
import os
import stat
from pathlib import Path

from pbvs_companion.errors import InputError

# Caps by what the file holds: a config or a calibration is a few kB, a key 32 bytes.
MAX_CONFIG_BYTES = 1 << 20
MAX_KEY_BYTES = 4096


class FileError(InputError):
    """A file that cannot be used: ``path`` and ``reason`` kept apart for ``key.path: reason`` reports."""

    def __init__(self, path: str | Path, reason: str) -> None:
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


def _size_text(n_bytes: int) -> str:
    return f"{n_bytes / (1 << 20):.0f} MiB" if n_bytes >= 1 << 20 else f"{n_bytes} bytes"


def check_input_file(path: str | Path, max_bytes: int | None = None) -> Path:
    """``path`` if it is an existing regular file of at most ``max_bytes``; InputError otherwise."""
    path = Path(path)
    try:
        info = path.stat()
    except FileNotFoundError:
        raise FileError(path, "no such file") from None
    except OSError as exc:
        raise FileError(path, f"cannot read: {exc.strerror or exc}") from None
    if stat.S_ISDIR(info.st_mode):
        raise FileError(path, "is a directory")
    if not stat.S_ISREG(info.st_mode):
        raise FileError(path, "not a regular file")
    if max_bytes is not None and info.st_size > max_bytes:
        raise FileError(path, f"larger than {_size_text(max_bytes)}")
    return path


def read_bounded(path: str | Path, max_bytes: int) -> bytes:
    """The bytes of a regular file of at most ``max_bytes`` (a file that grows past it is refused too)."""
    path = check_input_file(path, max_bytes)
    try:
        with open(path, "rb") as handle:
            data = handle.read(max_bytes + 1)
    except OSError as exc:
        raise FileError(path, f"cannot read: {exc.strerror or exc}") from None
    if len(data) > max_bytes:
        raise FileError(path, f"larger than {_size_text(max_bytes)}")
    return data


def read_text_bounded(path: str | Path, max_bytes: int) -> str:
    """:func:`read_bounded`, decoded as UTF-8."""
    try:
        return read_bounded(path, max_bytes).decode("utf-8")
    except UnicodeDecodeError:
        raise FileError(Path(path), "not UTF-8 text") from None


def check_output_path(path: str | Path) -> Path:
    """``path`` if a file can be written there now: not a directory, in a directory that takes it.

    The check creates the file (and removes it again if it did not exist), so a read-only file
    system, a full directory inode table or a missing parent fail here, before any work.
    """
    text = os.fspath(path)
    path = Path(path)
    if text.endswith(os.sep) or path.is_dir():
        raise FileError(text, "is a directory")
    parent = path.parent
    if not parent.is_dir():
        what = "no such directory" if not parent.exists() else "not a directory"
        raise FileError(text, f"{what} {str(parent)!r}")
    existed = path.exists()
    try:
        with open(path, "ab"):
            pass
    except OSError as exc:
        raise FileError(text, f"cannot write: {exc.strerror or exc}") from None
    if not existed:
        with contextlib.suppress(OSError):
            path.unlink()
    return path


__all__ = [
    "MAX_CONFIG_BYTES",
    "MAX_KEY_BYTES",
    "FileError",
    "check_input_file",
    "check_output_path",
    "read_bounded",
    "read_text_bounded",
]
