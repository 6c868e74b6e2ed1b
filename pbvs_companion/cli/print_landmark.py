"""``pbvs-companion print-landmark``: an ArUco marker or chessboard to print at its true size.

A PDF (exact physical size) or a PNG at a chosen DPI, with the id, dictionary and size on the
margin to match the target to its ``[[site.landmarks]]`` entry (docs/field-guide.md).
"""

from __future__ import annotations

import argparse

import numpy as np

from pbvs_companion.cli._args import float_in, int_in, output_file
from pbvs_companion.errors import InputError

_INCH_M = 0.0254
# A PNG is drawn in memory whole: 100 Mpx is a 2.5 m marker at 100 dpi, and 300 MB of RGB.
_MAX_PNG_PIXELS = 100_000_000


def _pattern(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected COLSxROWS, e.g. 9x7, got {text!r}") from None
    if not (2 <= cols <= 64 and 2 <= rows <= 64):
        raise argparse.ArgumentTypeError("a board needs 2 to 64 squares each way")
    return cols, rows


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    parser = subparsers.add_parser("print-landmark", help="write an ArUco marker or chessboard to print at true size")
    parser.add_argument("kind", choices=("aruco", "chessboard"))
    parser.add_argument("--out", required=True, type=output_file, help="FILE.pdf (true size) or FILE.png")
    parser.add_argument("--id", type=int_in(0, 4095), default=0, help="ArUco marker id")
    parser.add_argument("--dictionary", default="4X4_50", help="ArUco dictionary, e.g. 4X4_50")
    # The config's size_m range (site.landmarks); a square's side as the scenarios take it.
    parser.add_argument(
        "--size-m", type=float_in(0.0, 50.0, lo_open=True), default=1.0, help="ArUco outer side, black border included"
    )
    parser.add_argument("--pattern", type=_pattern, default=(9, 7), metavar="COLSxROWS", help="chessboard squares")
    parser.add_argument(
        "--square-m", type=float_in(0.0, 5.0, lo_open=True), default=0.10, help="chessboard square side"
    )
    parser.add_argument("--margin-m", type=float_in(0.0, 1.0, lo_open=True), default=0.05)
    parser.add_argument("--dpi", type=float_in(10.0, 2400.0), default=300.0, help="PNG resolution")
    parser.set_defaults(func=run)
    return parser


def aruco_image(dictionary: str, marker_id: int, pixels: int) -> np.ndarray:
    """The marker (black border included) as a ``pixels`` x ``pixels`` uint8 image."""
    import cv2

    attr = f"DICT_{dictionary.upper()}"
    if not hasattr(cv2.aruco, attr):
        raise InputError(f"argument --dictionary: unknown ArUco dictionary {dictionary!r}")
    aruco_dict = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, attr))
    count = aruco_dict.bytesList.shape[0]
    if not 0 <= marker_id < count:
        raise InputError(f"argument --id: {dictionary} holds ids 0 to {count - 1}")
    return cv2.aruco.generateImageMarker(aruco_dict, marker_id, pixels)


def chessboard_image(cols: int, rows: int, pixels_per_square: int) -> np.ndarray:
    """A board of ``cols`` x ``rows`` squares, black in the top-left corner."""
    board = (np.indices((rows, cols)).sum(axis=0) % 2 == 1).astype(np.uint8) * 255
    return np.kron(board, np.ones((pixels_per_square, pixels_per_square), np.uint8))


def run(args: argparse.Namespace) -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    suffix = args.out.suffix.lower()
    if suffix not in (".pdf", ".png"):
        raise InputError("argument --out: the file must end in .pdf or .png")
    if args.kind == "aruco":
        width_m = height_m = args.size_m
        image = aruco_image(args.dictionary, args.id, 600)
        label = f"ArUco {args.dictionary.upper()} id {args.id}: {args.size_m:.3f} m outer side, black border included"
    else:
        cols, rows = args.pattern
        width_m, height_m = cols * args.square_m, rows * args.square_m
        image = chessboard_image(cols, rows, 60)
        label = (
            f"Chessboard {cols}x{rows} squares of {args.square_m:.3f} m "
            f"({cols - 1}x{rows - 1} inner corners), {width_m:.3f} x {height_m:.3f} m"
        )
    margin = args.margin_m
    page_w, page_h = width_m + 2 * margin, height_m + 2 * margin
    if suffix == ".png":
        pixels = (page_w / _INCH_M * args.dpi) * (page_h / _INCH_M * args.dpi)
        if pixels > _MAX_PNG_PIXELS:
            raise InputError(
                f"argument --dpi: a {pixels / 1e6:.0f} Mpx PNG is over the {_MAX_PNG_PIXELS / 1e6:.0f} Mpx limit; "
                "lower --dpi or write a PDF"
            )
    fig = plt.figure(figsize=(page_w / _INCH_M, page_h / _INCH_M))
    ax = fig.add_axes((margin / page_w, margin / page_h, width_m / page_w, height_m / page_h))
    ax.imshow(image, cmap="gray", vmin=0, vmax=255, interpolation="nearest", extent=(0, width_m, 0, height_m))
    ax.set_axis_off()
    fig.text(
        0.5, margin / (2 * page_h), label, ha="center", va="center", fontsize=max(6.0, 0.3 * margin / _INCH_M * 72 / 2)
    )
    fig.savefig(args.out, dpi=args.dpi if suffix == ".png" else 72)
    plt.close(fig)
    print(f"wrote {args.out}: {label}; page {page_w:.3f} x {page_h:.3f} m")
    return 0
