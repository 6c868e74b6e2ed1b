"""``pbvs-companion locate``: output keys, negative coordinates, and every class of bad input."""

from __future__ import annotations

import datetime as dt
import json
import math
import subprocess
import sys

import pytest

from pbvs_companion.cli import main
from pbvs_companion.model.declination import declination_rad

BASE = ["locate", "--landmark", "26.054807,119.198058,10", "--height-above-landmark", "5", "--tilt", "70"]


def _exit_code(argv):
    """main()'s status, whether argparse exits or the command returns."""
    try:
        return main(argv)
    except SystemExit as exc:
        return exc.code


def _json(capsys, argv):
    assert main([*argv, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_json_has_the_documented_keys(capsys):
    out = _json(capsys, [*BASE, "--azimuth", "45"])
    assert set(out) == {
        "lat_deg",
        "lon_deg",
        "alt_m",
        "ground_range_m",
        "bearing_from_landmark_deg",
        "declination_deg",
        "model",
    }
    assert out["ground_range_m"] == pytest.approx(5.0 * math.tan(math.radians(70.0)))
    assert out["bearing_from_landmark_deg"] == pytest.approx(225.0)
    assert out["alt_m"] == pytest.approx(15.0)
    assert out["declination_deg"] == 0.0
    assert out["lat_deg"] < 26.054807
    assert out["lon_deg"] < 119.198058


def test_sigmas_add_accuracy_keys(capsys):
    out = _json(
        capsys,
        [*BASE, "--azimuth", "0", "--sigma-tilt-deg", "1", "--sigma-azimuth-deg", "0.5", "--sigma-height-m", "0.2"],
    )
    assert out["horiz_accuracy_m"] == pytest.approx(math.hypot(out["sigma_north_m"], out["sigma_east_m"]))
    s = 5.0 * math.tan(math.radians(70.0))
    assert out["sigma_east_m"] == pytest.approx(s * math.radians(0.5), rel=1e-3)


def test_magnetic_azimuth_applies_the_wmm_declination(capsys):
    out = _json(capsys, [*BASE, "--azimuth", "45", "--azimuth-ref", "magnetic", "--date", "2026-12-14"])
    expected = math.degrees(declination_rad(26.054807, 119.198058, dt.date(2026, 12, 14), 10.0))
    assert out["declination_deg"] == pytest.approx(expected)
    # Within the meridian convergence over 14 m (4e-5 deg) of the look direction reversed.
    assert out["bearing_from_landmark_deg"] == pytest.approx(225.0 + expected, abs=1e-3)


def test_spherical_model_and_pixel(capsys):
    sph = _json(capsys, [*BASE, "--azimuth", "45", "--model", "spherical"])
    assert sph["model"] == "spherical"
    pix = _json(
        capsys, [*BASE, "--azimuth", "0", "--pixel", "959.5,639.5", "--intrinsics", "2058.9,2058.9,959.5,539.5"]
    )
    assert pix["ground_range_m"] < 5.0 * math.tan(math.radians(70.0))  # the landmark is below the centre


@pytest.mark.parametrize("form", ["split", "joined"])
def test_negative_coordinates_in_both_forms(capsys, form):
    landmark = ["--landmark", "-33.86,151.21,5"] if form == "split" else ["--landmark=-33.86,151.21,5"]
    out = _json(capsys, ["locate", *landmark, "--height-above-landmark", "5", "--tilt", "30", "--azimuth", "-90"])
    assert out["lat_deg"] == pytest.approx(-33.86, abs=1e-4)
    assert out["lon_deg"] > 151.21  # looking west: the UAV is east of the landmark


def test_human_output_is_one_line(capsys):
    assert main([*BASE, "--azimuth", "45"]) == 0
    out = capsys.readouterr().out
    assert out.count("\n") == 1
    assert "UAV at" in out


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--azimuth", "45", "--tilt", "90"], "--tilt"),
        (["--azimuth", "45", "--tilt", "-1"], "--tilt"),
        (["--azimuth", "north"], "--azimuth"),
        (["--azimuth", "45", "--pixel", "100,200"], "--pixel"),
        (["--azimuth", "45", "--pixel", "100"], "--pixel"),
        (["--azimuth", "45", "--height-above-landmark", "-5"], "--height-above-landmark"),
        (["--azimuth", "45", "--date", "14/12/2026"], "--date"),
        (["--azimuth", "45", "--sigma-tilt-deg", "nan"], "--sigma-tilt-deg"),
        (["--azimuth", "45", "--model", "flat"], "--model"),
    ],
)
def test_bad_input_exits_2_with_one_line_naming_the_argument(capsys, extra, needle):
    assert _exit_code([*BASE, *extra]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert needle in err


@pytest.mark.parametrize("landmark", ["91,0,0", "-90.5,0,0", "0,181,0", "1,2", "a,b,c"])
def test_bad_landmark(capsys, landmark):
    argv = ["locate", f"--landmark={landmark}", "--height-above-landmark", "5", "--tilt", "10", "--azimuth", "0"]
    assert _exit_code(argv) == 2
    assert "--landmark" in capsys.readouterr().err


def test_ray_that_never_meets_the_plane(capsys):
    argv = [*BASE[:-1], "85", "--azimuth", "0", "--pixel", "960,-3000", "--intrinsics", "1000,1000,960,540"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "never meets" in err
    assert err.count("\n") == 1


def test_console_script_bad_input_has_no_traceback():
    proc = subprocess.run(
        [sys.executable, "-m", "pbvs_companion", *BASE[:-1], "95", "--azimuth", "0"],
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0
