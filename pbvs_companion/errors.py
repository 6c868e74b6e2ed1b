"""The one exception tree of pbvs-companion (docs/architecture.md).

A *config* or *input* error is our own misuse or misconfiguration: fatal, reported once by the CLI
with exit status 2. A peer's garbage (gimbal, flight controller, camera) is no exception: each
decoder counts and drops it, so it can never kill the daemon.
"""

from __future__ import annotations


class PbvsError(Exception):
    """Base of every error pbvs-companion raises on purpose."""


class InputError(PbvsError, ValueError):
    """A value given by the user (CLI argument, function argument) is out of its domain."""


class ConfigError(PbvsError):
    """The config file is missing, not TOML, or fails validation.

    ``problems`` holds one ``(key_path, reason)`` pair per error so that the CLI can print them
    all at once as ``key.path: reason``.
    """

    def __init__(self, problems: list[tuple[str, str]]) -> None:
        self.problems = list(problems)
        super().__init__("; ".join(f"{path}: {reason}" for path, reason in self.problems))


class GeometryError(InputError):
    """The line of sight never meets the landmark plane, or the geometry is degenerate."""


class LinkError(PbvsError):
    """A transport is down or could not be opened."""
