"""The base every config model derives from: strict, frozen, no unknown keys, only finite numbers."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Self

from pydantic import BaseModel, ConfigDict, Field, model_validator


class Section(BaseModel):
    """A config section. Unknown keys are errors; values are immutable once loaded.

    Every float, in every section, nested tuple and optional included, must be finite: TOML
    writes ``inf`` and ``nan``, and an infinite focal length or lever arm would otherwise pass an
    open range (``gt=0``) and make every fix wrong while it claims to be right.
    """

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)


def positive(default: Any, *, le: float, description: str | None = None) -> Any:
    """A field above zero and at most ``le``: the range of most rates, periods, gains and sigmas."""
    return Field(default=default, gt=0.0, le=le, description=description)


def non_negative(default: Any, *, le: float, description: str | None = None) -> Any:
    """A field from zero (which usually turns the effect off) to ``le``."""
    return Field(default=default, ge=0.0, le=le, description=description)


class ReconnectingSection(Section):
    """A link's section with a capped reconnect backoff: ``reconnect_backoff_min_s`` must not exceed
    ``reconnect_backoff_max_s``. Each section declares the two keys, with its own defaults."""

    if TYPE_CHECKING:
        reconnect_backoff_min_s: float
        reconnect_backoff_max_s: float

    @model_validator(mode="after")
    def _backoff_ordered(self) -> Self:
        if self.reconnect_backoff_min_s > self.reconnect_backoff_max_s:
            raise ValueError("reconnect_backoff_min_s must not exceed reconnect_backoff_max_s")
        return self
