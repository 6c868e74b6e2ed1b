"""The run's figure, laid out like the paper's Figure 14 (matplotlib, Agg: no display needed).

Panels: (a) the trajectory, truth vs PBVS vs GNSS, in metres north/east of landmark 0;
(b) latitude and (c) longitude against time; (d) the truth's speed; (e) the error radius of PBVS
and of GNSS against time. Time panels shade the intervals the daemon was engaged.
"""

from __future__ import annotations

from pathlib import Path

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


def plot_run(trace: RunTrace, path: str | Path, *, title: str | None = None, dpi: int = 90) -> Path:
    """Write the Figure-14-like PNG of ``trace`` to ``path`` and return the path."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    path = Path(path)
    tt = np.asarray(trace.truth_t_s, dtype=float)
    tn = np.asarray(trace.truth_north_m, dtype=float)
    te = np.asarray(trace.truth_east_m, dtype=float)
    ft = np.asarray(trace.fix_t_s, dtype=float)
    fn = np.asarray(trace.fix_north_m, dtype=float)
    fe = np.asarray(trace.fix_east_m, dtype=float)
    gt = np.asarray(trace.gnss_t_s, dtype=float)
    gn = np.asarray(trace.gnss_north_m, dtype=float)
    ge = np.asarray(trace.gnss_east_m, dtype=float)
    st, sf, sg = _thin(tt.size, 2000), _thin(ft.size, 3000), _thin(gt.size, 2000)
    tt, tn, te = tt[st], tn[st], te[st]
    ft, fn, fe = ft[sf], fn[sf], fe[sf]
    ftn, fte = np.asarray(trace.truth_fix_north_m)[sf], np.asarray(trace.truth_fix_east_m)[sf]
    gt, gn, ge = gt[sg], gn[sg], ge[sg]

    fig = plt.figure(figsize=(12.0, 10.0))
    grid = fig.add_gridspec(3, 2, hspace=0.45, wspace=0.25)
    ax_traj = fig.add_subplot(grid[0:2, 0])
    ax_lat = fig.add_subplot(grid[0, 1])
    ax_lon = fig.add_subplot(grid[1, 1], sharex=ax_lat)
    ax_speed = fig.add_subplot(grid[2, 0], sharex=ax_lat)
    ax_err = fig.add_subplot(grid[2, 1], sharex=ax_lat)

    ax_traj.plot(te, tn, color=_TRUTH, lw=1.5, label="truth")
    ax_traj.plot(fe, fn, ".", color=_PBVS, ms=2.0, label="PBVS")
    if gt.size:
        ax_traj.plot(ge, gn, ".", color=_GNSS, ms=2.0, label="GNSS")
    ax_traj.plot([0.0], [0.0], "ks", ms=6, label="landmark 0")
    ax_traj.set(xlabel="east (m)", ylabel="north (m)", title="(a) trajectory")
    ax_traj.set_aspect("equal", adjustable="datalim")
    ax_traj.legend(loc="best", fontsize=8)
    ax_traj.grid(alpha=0.3)

    ref_lat, ref_lon = trace.ref_lat_deg, trace.ref_lon_deg
    for ax, index, label in ((ax_lat, 0, "(b) latitude (deg)"), (ax_lon, 1, "(c) longitude (deg)")):
        for t, n, e, style, color, name in (
            (tt, tn, te, "-", _TRUTH, "truth"),
            (ft, fn, fe, ".", _PBVS, "PBVS"),
            (gt, gn, ge, ".", _GNSS, "GNSS"),
        ):
            if t.size:
                ax.plot(t, _geodetic(ref_lat, ref_lon, n, e)[index], style, color=color, ms=2.0, lw=1.2, label=name)
        ax.set_title(label)
        ax.ticklabel_format(axis="y", useOffset=False, style="plain")
        ax.grid(alpha=0.3)
    if ax_lat.get_legend_handles_labels()[0]:
        ax_lat.legend(loc="best", fontsize=8)

    if tt.size >= 2:
        speed = np.hypot(np.gradient(tn, tt), np.gradient(te, tt))
        ax_speed.plot(tt, speed, color=_TRUTH, lw=1.2)
    ax_speed.set(title="(d) horizontal speed (m/s)", xlabel="time (s)")
    ax_speed.grid(alpha=0.3)

    if ft.size:
        ax_err.plot(ft, np.hypot(fn - ftn, fe - fte), ".", color=_PBVS, ms=2.0, label="PBVS")
    if gt.size and tt.size >= 2:
        g_err = np.hypot(gn - np.interp(gt, tt, tn), ge - np.interp(gt, tt, te))
        ax_err.plot(gt, g_err, ".", color=_GNSS, ms=2.0, label="GNSS")
        ax_err.set_yscale("symlog", linthresh=1.0)
    ax_err.set(title="(e) error radius (m)", xlabel="time (s)")
    if ax_err.get_legend_handles_labels()[0]:
        ax_err.legend(loc="best", fontsize=8)
    ax_err.grid(alpha=0.3)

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
