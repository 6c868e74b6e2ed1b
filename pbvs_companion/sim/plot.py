"""The run's figure, laid out like the paper's Figure 14 (matplotlib, Agg: no display needed).

The panels: docs/simulator.md, "The plot".
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from pbvs_companion.model.geodesy import offset_ne_to_geodetic
from pbvs_companion.report import RunTrace, engaged_intervals

_TRUTH, _PBVS, _GNSS = "tab:blue", "tab:red", "0.55"


def _geodetic(ref_lat: float, ref_lon: float, north: NDArray, east: NDArray) -> tuple[NDArray, NDArray]:
    if north.size == 0:
        return np.empty(0), np.empty(0)
    out = np.array(
        [offset_ne_to_geodetic(ref_lat, ref_lon, float(n), float(e)) for n, e in zip(north, east, strict=True)]
    )
    return out[:, 0], out[:, 1]


def _thin(n: int, most: int) -> slice:
    """Every k-th sample so that at most ``most`` are drawn (the figure stays small and quick)."""
    return slice(None, None, max(1, -(-n // most)))


@dataclass(frozen=True, slots=True)
class _Series:
    """One track of the figure, thinned: times (s) and metres north/east of landmark 0."""

    t_s: NDArray
    north_m: NDArray
    east_m: NDArray


def _series(t_s: object, north_m: object, east_m: object, most: int) -> tuple[_Series, slice]:
    t = np.asarray(t_s, dtype=float)
    keep = _thin(t.size, most)
    return _Series(t[keep], np.asarray(north_m, dtype=float)[keep], np.asarray(east_m, dtype=float)[keep]), keep


def _trajectory(ax: Any, truth: _Series, fix: _Series, gnss: _Series) -> None:
    ax.plot(truth.east_m, truth.north_m, color=_TRUTH, lw=1.5, label="truth")
    ax.plot(fix.east_m, fix.north_m, ".", color=_PBVS, ms=2.0, label="PBVS")
    if gnss.t_s.size:
        ax.plot(gnss.east_m, gnss.north_m, ".", color=_GNSS, ms=2.0, label="GNSS")
    ax.plot([0.0], [0.0], "ks", ms=6, label="landmark 0")
    ax.set(xlabel="east (m)", ylabel="north (m)", title="(a) trajectory")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)


def _lat_lon(ax_lat: Any, ax_lon: Any, trace: RunTrace, truth: _Series, fix: _Series, gnss: _Series) -> None:
    ref_lat, ref_lon = trace.ref_lat_deg, trace.ref_lon_deg
    for ax, index, label in ((ax_lat, 0, "(b) latitude (deg)"), (ax_lon, 1, "(c) longitude (deg)")):
        for series, style, color, name in (
            (truth, "-", _TRUTH, "truth"),
            (fix, ".", _PBVS, "PBVS"),
            (gnss, ".", _GNSS, "GNSS"),
        ):
            if series.t_s.size:
                degrees = _geodetic(ref_lat, ref_lon, series.north_m, series.east_m)[index]
                ax.plot(series.t_s, degrees, style, color=color, ms=2.0, lw=1.2, label=name)
        ax.set_title(label)
        ax.ticklabel_format(axis="y", useOffset=False, style="plain")
        ax.grid(alpha=0.3)
    if ax_lat.get_legend_handles_labels()[0]:
        ax_lat.legend(loc="best", fontsize=8)


def _speed(ax: Any, truth: _Series) -> None:
    if truth.t_s.size >= 2:
        speed = np.hypot(np.gradient(truth.north_m, truth.t_s), np.gradient(truth.east_m, truth.t_s))
        ax.plot(truth.t_s, speed, color=_TRUTH, lw=1.2)
    ax.set(title="(d) horizontal speed (m/s)", xlabel="time (s)")
    ax.grid(alpha=0.3)


def _error(ax: Any, truth: _Series, fix: _Series, fix_truth: _Series, gnss: _Series) -> None:
    if fix.t_s.size:
        ax.plot(
            fix.t_s,
            np.hypot(fix.north_m - fix_truth.north_m, fix.east_m - fix_truth.east_m),
            ".",
            color=_PBVS,
            ms=2.0,
            label="PBVS",
        )
    if gnss.t_s.size and truth.t_s.size >= 2:
        g_err = np.hypot(
            gnss.north_m - np.interp(gnss.t_s, truth.t_s, truth.north_m),
            gnss.east_m - np.interp(gnss.t_s, truth.t_s, truth.east_m),
        )
        ax.plot(gnss.t_s, g_err, ".", color=_GNSS, ms=2.0, label="GNSS")
        ax.set_yscale("symlog", linthresh=1.0)
    ax.set(title="(e) error radius (m)", xlabel="time (s)")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)


def plot_run(trace: RunTrace, path: str | Path, *, title: str | None = None, dpi: int = 90) -> Path:
    """Write the Figure-14-like PNG of ``trace`` to ``path`` and return the path."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    path = Path(path)
    truth, _ = _series(trace.truth_t_s, trace.truth_north_m, trace.truth_east_m, 2000)
    fix, keep = _series(trace.fix_t_s, trace.fix_north_m, trace.fix_east_m, 3000)
    fix_truth = _Series(fix.t_s, np.asarray(trace.truth_fix_north_m)[keep], np.asarray(trace.truth_fix_east_m)[keep])
    gnss, _ = _series(trace.gnss_t_s, trace.gnss_north_m, trace.gnss_east_m, 2000)

    fig = plt.figure(figsize=(12.0, 10.0))
    grid = fig.add_gridspec(3, 2, hspace=0.45, wspace=0.25)
    ax_traj = fig.add_subplot(grid[0:2, 0])
    ax_lat = fig.add_subplot(grid[0, 1])
    ax_lon = fig.add_subplot(grid[1, 1], sharex=ax_lat)
    ax_speed = fig.add_subplot(grid[2, 0], sharex=ax_lat)
    ax_err = fig.add_subplot(grid[2, 1], sharex=ax_lat)
    _trajectory(ax_traj, truth, fix, gnss)
    _lat_lon(ax_lat, ax_lon, trace, truth, fix, gnss)
    _speed(ax_speed, truth)
    _error(ax_err, truth, fix, fix_truth, gnss)

    for start, end in engaged_intervals(trace.engaged_t_s, trace.engaged, trace.duration_s):
        for ax in (ax_lat, ax_lon, ax_speed, ax_err):
            ax.axvspan(start, end, color="tab:green", alpha=0.12, lw=0)
    ax_err.set_xlim(0.0, trace.duration_s)
    fig.suptitle(title or f"{trace.scenario}, seed {trace.seed} (green: PBVS engaged)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


__all__ = ["plot_run"]
