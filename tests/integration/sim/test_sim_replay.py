"""Record a short simulated flight through the real daemon, then replay it (issue 7, replay)."""

from __future__ import annotations

import gzip
import json
import math
from pathlib import Path

import numpy as np
import pytest

from pbvs_companion.cli import main
from pbvs_companion.config.estimation import FilterConfig
from pbvs_companion.daemon.recorder import read_records, to_message
from pbvs_companion.replay import replay_file
from pbvs_companion.sim.runner import SimOptions, SimResult, run_simulation
from pbvs_companion.sim.scenario import load_scenario, with_overrides

pytestmark = pytest.mark.virtual_clock

# paper-sim's GNSS is good for its first 10 s: a 10 s run has the truth and good GNSS throughout.
_DURATION_S = 10.0
# Measured (seeds 4-6): the replayed estimates equal the live ones bit for bit, and so do the
# report's error statistics and NEES (0.0: the recording holds the truth at every detection).
_SAME_ESTIMATE_M = 1e-9
_SAME_REPORT_M = 1e-9


@pytest.fixture(scope="module")
def flight(tmp_path_factory: pytest.TempPathFactory) -> tuple[SimResult, Path]:
    work = tmp_path_factory.mktemp("replay")
    scenario = with_overrides(load_scenario("paper-sim"), duration_s=_DURATION_S, seed=4)
    path = work / "flight.pbvsrec"
    result = run_simulation(SimOptions(scenario=scenario, work_dir=work, record=path))
    assert result.report["fixes"] > 50, result.report
    return result, path


def _rewrite(src: Path, dst: Path, keep) -> Path:
    with gzip.open(dst, "wt", encoding="utf-8") as out:
        for record in read_records(src):
            kept = keep(record)
            for line in kept if isinstance(kept, list) else [] if kept is None else [kept]:
                out.write(json.dumps(line) + "\n")
    return dst


def test_replay_with_the_recorded_config_reproduces_the_live_fixes(flight) -> None:
    live, path = flight
    replay = replay_file(path)
    assert replay.reference == "truth"
    trace = live.trace
    assert replay.trace.fix_t_s.size == trace.fix_t_s.size
    np.testing.assert_array_equal(replay.trace.fix_t_s, trace.fix_t_s)
    gap_m = np.hypot(replay.trace.fix_north_m - trace.fix_north_m, replay.trace.fix_east_m - trace.fix_east_m)
    assert float(np.max(gap_m)) <= _SAME_ESTIMATE_M
    recorded_fixes = [to_message(r) for r in read_records(path) if r["kind"] == "Fix"]
    assert [f.fix for f in replay.fixes] == recorded_fixes
    assert replay.report["replay"]["vs_recorded_m"]["max"] <= _SAME_ESTIMATE_M
    for key in ("mean", "rmse", "max", "min", "median"):
        assert replay.report["error_radius_m"][key] == pytest.approx(
            live.report["error_radius_m"][key], abs=_SAME_REPORT_M
        )
    assert replay.report["fixes"] == live.report["fixes"]
    assert replay.report["predicted_sigma_m"] == pytest.approx(live.report["predicted_sigma_m"], rel=1e-9)
    assert replay.report["nees_mean"] == pytest.approx(live.report["nees_mean"], rel=1e-9)
    # Live lock counts a frame the busy daemon dropped as not locked; the recording has only the
    # frames it processed. The same figure when it dropped none, never a lower one.
    if replay.trace.frame_t_s.size == trace.frame_t_s.size:
        assert replay.report["lock_fraction"] == pytest.approx(live.report["lock_fraction"], abs=0.02)
    else:
        assert replay.trace.frame_t_s.size < trace.frame_t_s.size
        assert replay.report["lock_fraction"] >= live.report["lock_fraction"] - 0.02


def test_replay_with_a_changed_config_changes_the_report(flight) -> None:
    _, path = flight
    baseline = replay_file(path).report
    # A 3 degree declination error turns the fix about the landmark: ~0.8 m at paper-sim's range,
    # with the magnetometer alone giving the azimuth.
    declination = {"declination": {"source": "fixed", "fixed_deg": -3.0}}
    mag_only = {"estimation": {"landmark_attitude": {"enabled": False}}}
    mag_baseline = replay_file(path, override=mag_only).report
    skewed = replay_file(path, override={**mag_only, "site": declination}).report
    assert skewed["error_radius_m"]["mean"] > mag_baseline["error_radius_m"]["mean"] + 0.2
    assert skewed["replay"]["vs_recorded_m"]["median"] > 0.2
    # The landmark attitude (the default) takes the azimuth from the board's surveyed yaw instead:
    # the same declination error then costs a small part of that.
    corrected = replay_file(path, override={"site": declination}).report
    assert corrected["error_radius_m"]["mean"] - baseline["error_radius_m"]["mean"] < 0.1 * (
        skewed["error_radius_m"]["mean"] - mag_baseline["error_radius_m"]["mean"]
    )
    # Ten times the position filter's process noise: a wider predicted sigma, the same fixes (by
    # 4 % only: most of the sigma is the fixes' slow errors, which the filter cannot average).
    psd = FilterConfig().accel_psd_m2_s3 * 10.0
    loose = replay_file(path, override={"estimation": {"filter": {"accel_psd_m2_s3": psd}}}).report
    assert loose["predicted_sigma_m"] > baseline["predicted_sigma_m"]
    assert loose["replay"]["fixes"] == baseline["replay"]["fixes"]
    # Without the slow errors' consider term the filter claims more than it knows: a narrower
    # predicted sigma from the same fixes (measured 0.47x; the magnetometer's azimuth is the
    # largest slow error, which the landmark attitude takes out).
    naive_filter = {"landmark_attitude": {"enabled": False}, "filter": {"slow_error_correlation_s": 0.0}}
    naive = replay_file(path, override={"estimation": naive_filter}).report
    assert naive["predicted_sigma_m"] < mag_baseline["predicted_sigma_m"] * 0.9
    assert naive["replay"]["fixes"] == mag_baseline["replay"]["fixes"]


def test_a_recording_without_truth_is_scored_against_gnss(flight, tmp_path: Path) -> None:
    live, path = flight

    def run_like(record: dict) -> dict | None:
        if record["kind"] == "truth":
            return None
        if record["kind"] == "header":
            return {k: v for k, v in record.items() if k not in ("scenario", "t0_ns")}
        return record

    replay = replay_file(_rewrite(path, tmp_path / "run.pbvsrec", run_like))
    assert replay.reference == "gnss"
    report = replay.report
    assert report["fixes"] >= 0.9 * live.report["fixes"]
    # The simulated receiver reports h_acc 1 m: PBVS vs GNSS is that error, not PBVS's own.
    radius = report["error_radius_m"]
    assert 0.2 < radius["mean"] < 3.0, radius
    assert radius["mean"] > live.report["error_radius_m"]["mean"]
    assert report["replay"]["vs_recorded_m"]["max"] <= _SAME_ESTIMATE_M


def test_a_cut_off_recording_replays_up_to_its_end(flight, tmp_path: Path) -> None:
    _, path = flight
    full = replay_file(path)
    data = path.read_bytes()
    cut = tmp_path / "cut.pbvsrec"
    cut.write_bytes(data[: int(len(data) * 0.6)])  # no gzip trailer, a half-written block
    part = replay_file(cut)
    assert part.cut_off
    n = len(part.replayed)
    assert 0 < n < len(full.replayed)
    assert [e for _, e in part.replayed] == [e for _, e in full.replayed[:n]]
    assert main(["replay", str(cut)]) == 0


def test_replay_command_writes_report_and_plot(flight, tmp_path: Path, capsys) -> None:
    _, path = flight
    override = tmp_path / "tune.toml"
    override.write_text("version = 1\n[estimation.filter]\naccel_psd_m2_s3 = 1.0\n", encoding="utf-8")
    report_path, plot_path = tmp_path / "r.json", tmp_path / "p.png"
    code = main(
        ["replay", str(path), "--config", str(override), "--report", str(report_path), "--plot", str(plot_path)]
    )
    assert code == 0
    out = capsys.readouterr().out
    assert "pbvs-companion replay: paper-sim" in out
    assert "RMSE" in out
    report = json.loads(report_path.read_text(encoding="utf-8"))
    assert report["replay"]["reference"] == "truth"
    assert math.isfinite(report["error_radius_m"]["rmse"])
    assert plot_path.stat().st_size > 10_000


@pytest.mark.parametrize(
    ("make", "config_text", "expected"),
    [
        (None, None, "no such file"),
        (lambda p: p.write_text("not a recording\n"), None, "not a pbvs-companion recording"),
        (lambda p: p.write_bytes(gzip.compress(b'{"kind": "x"}\n')), None, "not a pbvs-companion recording"),
        ("flight", "version = 1\n[estimation.filter]\nbogus = 1\n", "estimation.filter.bogus: unknown key"),
        ("flight", "version = 1\n[estimation\n", "invalid TOML"),
        ("flight", "version = 1\n[estimation.filter]\naccel_psd_m2_s3 = -1\n", "accel_psd_m2_s3"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(flight, tmp_path: Path, capsys, make, config_text, expected) -> None:
    _, recording = flight
    path = tmp_path / "in.pbvsrec"
    if make == "flight":
        path = recording
    elif make is not None:
        make(path)
    argv = ["replay", str(path)]
    if config_text is not None:
        cfg = tmp_path / "c.toml"
        cfg.write_text(config_text, encoding="utf-8")
        argv += ["--config", str(cfg)]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert expected in err
    assert "Traceback" not in err


def test_replay_holds_what_the_daemon_held_by_its_trust_records(flight, tmp_path: Path) -> None:
    """A `trust` record (the integrity test's) holds the FC velocity and the GNSS learning in replay too."""
    _, path = flight
    held = {"kind": "trust", "gnss_trusted": False, "fc_velocity_trusted": False}

    def trust_after_header(record: dict) -> dict | list[dict]:
        return [record, {**held, "t_ns": 0}] if record["kind"] == "header" else record

    def without_velocity(record: dict) -> dict | None:
        return None if record["kind"] == "VehicleVelocity" else record

    def engaged_after_header(record: dict) -> dict | list[dict]:
        engaged = {"kind": "transition", "t_ns": 0, "engaged": True, "reason": "test"}
        return [record, engaged] if record["kind"] == "header" else record

    full = replay_file(path)
    trusted_none = replay_file(_rewrite(path, tmp_path / "held.pbvsrec", trust_after_header))
    reference = replay_file(
        _rewrite(
            _rewrite(path, tmp_path / "nov.pbvsrec", without_velocity), tmp_path / "ref.pbvsrec", engaged_after_header
        )
    )
    held_n = [e.lat_deg for _, e in trusted_none.replayed]
    assert held_n == [e.lat_deg for _, e in reference.replayed]
    assert held_n != [e.lat_deg for _, e in full.replayed]  # the FC velocity counts: holding it shows
