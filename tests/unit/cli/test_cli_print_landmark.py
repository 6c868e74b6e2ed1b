"""``print-landmark`` writes a target that OpenCV reads back at the printed size and id."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from pbvs_companion.cli import main


def test_aruco_png_is_detected_with_its_id_at_true_size(tmp_path, capsys):
    out = tmp_path / "m.png"
    assert main(["print-landmark", "aruco", "--id", "7", "--size-m", "0.2", "--dpi", "100", "--out", str(out)]) == 0
    assert "id 7" in capsys.readouterr().out
    gray = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50))
    corners, ids, _ = detector.detectMarkers(gray)
    assert ids is not None
    assert ids.ravel().tolist() == [7]
    side_px = np.linalg.norm(corners[0][0][0] - corners[0][0][1])
    assert side_px == pytest.approx(0.2 / 0.0254 * 100, rel=0.02)


def test_chessboard_png_has_the_inner_corners(tmp_path):
    out = tmp_path / "c.png"
    assert (
        main(
            [
                "print-landmark",
                "chessboard",
                "--pattern",
                "9x7",
                "--square-m",
                "0.02",
                "--dpi",
                "150",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    gray = cv2.imread(str(out), cv2.IMREAD_GRAYSCALE)
    found, _ = cv2.findChessboardCorners(gray, (8, 6))
    assert found


def test_pdf_page_is_true_size(tmp_path):
    out = tmp_path / "m.pdf"
    assert main(["print-landmark", "aruco", "--size-m", "0.5", "--margin-m", "0.05", "--out", str(out)]) == 0
    import re

    box = re.search(rb"/MediaBox \[ *0 0 ([0-9.]+) ([0-9.]+) *\]", out.read_bytes())
    assert box is not None
    # (0.5 + 2 * 0.05) m = 0.6 m = 1700.8 pt
    assert float(box.group(1)) == pytest.approx(0.6 / 0.0254 * 72, abs=0.01)
    assert float(box.group(2)) == pytest.approx(0.6 / 0.0254 * 72, abs=0.01)


@pytest.mark.parametrize(
    "argv",
    [
        ["print-landmark", "aruco", "--id", "99", "--out", "x.png"],
        ["print-landmark", "aruco", "--dictionary", "9X9_1", "--out", "x.png"],
        ["print-landmark", "aruco", "--out", "x.jpg"],
        ["print-landmark", "chessboard", "--pattern", "9by7", "--out", "x.png"],
    ],
)
def test_bad_input_exits_2(tmp_path, monkeypatch, capsys, argv):
    monkeypatch.chdir(tmp_path)
    try:
        code = main(argv)
    except SystemExit as exc:
        code = exc.code
    assert code == 2
    assert capsys.readouterr().err.count("\n") == 1
