"""The Figure-14-like plot writes a PNG."""

from __future__ import annotations

import numpy as np

from pbvs_companion.report import RunTrace
from pbvs_companion.sim.plot import plot_run


def test_plot_writes_a_png(tmp_path):
    t = np.linspace(0.0, 20.0, 201)
    north, east = 5.0 * np.cos(t / 5.0), 5.0 * np.sin(t / 5.0)
    ft = t[20::2]
    trace = RunTrace(
        scenario="unit",
        seed=1,
        duration_s=20.0,
        ref_lat_deg=26.054807,
        ref_lon_deg=119.198058,
        fix_t_s=ft,
        fix_north_m=np.interp(ft, t, north) + 0.1,
        fix_east_m=np.interp(ft, t, east) - 0.1,
        fix_cov_ne_m2=np.tile(np.eye(2) * 0.01, (ft.size, 1, 1)),
        truth_fix_north_m=np.interp(ft, t, north),
        truth_fix_east_m=np.interp(ft, t, east),
        engaged_t_s=np.array([0.0, 5.0, 15.0]),
        engaged=np.array([False, True, False]),
        truth_t_s=t,
        truth_north_m=north,
        truth_east_m=east,
        gnss_t_s=t[::5],
        gnss_north_m=north[::5] + 1.0,
        gnss_east_m=east[::5],
    )
    out = plot_run(trace, tmp_path / "sub" / "fig.png", dpi=40)
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    assert 5_000 < len(data) < 500_000


def test_plot_of_an_empty_run(tmp_path):
    out = plot_run(RunTrace(scenario="empty", seed=0, duration_s=1.0), tmp_path / "e.png", dpi=30)
    assert out.read_bytes()[:4] == b"\x89PNG"
