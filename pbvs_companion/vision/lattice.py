"""The paper's threshold-contour chessboard finder (section 3.2), indexed into the board's lattice.

Dark squares found by threshold and contour are grouped, indexed on the board's diagonal lattice
and fitted with a homography; only a group that spans exactly the board is accepted, which keeps
clutter from being taken for a board (docs/vision.md, "Detectors").
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from pbvs_companion.messages import Detection
from pbvs_companion.vision.detector import Gray, Roi, WorkImage, cut, may_enlarge, upscaled

Array = NDArray[np.float64]

# The lattice search's cost model (tools/vision_bench.py, 2-core x86, one thread, p99 with margin).
_COST_MS_PER_MPX = 12.0  # includes the second pass on a miss
_COST_MS_PER_MPX_RESIZE = 0.6  # box average by an integer ratio, then bilinear (detector.cut)


@dataclass(frozen=True, slots=True)
class BoardFit:
    """A board found in one image. ``H`` maps board coordinates in squares to that image's pixels.

    Board coordinates: ``(0, 0)`` is one outer corner, ``(cols, rows)`` the opposite one; the
    board's centre is ``(cols / 2, rows / 2)``. ``square_px`` is the median dark-square side.
    """

    H: Array
    cols: int
    rows: int
    square_px: float
    rms_px: float


def _odd(n: float) -> int:
    k = max(3, round(n))
    return k if k % 2 == 1 else k + 1


def _quad(cnt: NDArray[np.int32], perimeter: float) -> NDArray[np.int32] | None:
    """The contour as a convex quadrilateral, if some polygon tolerance makes it one.

    Small eroded squares under perspective are thin rhombi with rounded tips: one tolerance
    either keeps a tip's extra vertices or folds the rhombus into a triangle.
    """
    for eps in (0.04, 0.07, 0.1):
        poly = cv2.approxPolyDP(cnt, eps * perimeter, True)
        if len(poly) == 4:
            return poly if cv2.isContourConvex(poly) else None
        if len(poly) < 4:
            return None
    return None


def find_squares(
    gray: NDArray[np.uint8],
    *,
    block_px: int | None = None,
    c: float = 25.0,
    min_side_px: float = 3.0,
    erode_px: int = 3,
    equalize: bool = True,
) -> tuple[Array, Array]:
    """Dark quadrilateral blobs: their centroids, shape (n, 2), and side lengths, shape (n,)."""
    h, w = gray.shape
    img = cv2.equalizeHist(gray) if equalize else gray
    block = _odd(block_px if block_px is not None else min(h, w) / 8.0)
    binary = cv2.adaptiveThreshold(img, 255, cv2.ADAPTIVE_THRESH_MEAN_C, cv2.THRESH_BINARY_INV, min(block, 255), c)
    # Dilating the bright part = eroding the dark squares: they then no longer touch at corners.
    binary = cv2.erode(binary, cv2.getStructuringElement(cv2.MORPH_RECT, (erode_px, erode_px)))
    contours, hierarchy = cv2.findContours(binary, cv2.RETR_CCOMP, cv2.CHAIN_APPROX_SIMPLE)
    if hierarchy is None:
        return np.zeros((0, 2)), np.zeros(0)
    centers, sides = [], []
    max_area = 0.05 * h * w
    min_area = min_side_px * min_side_px
    for cnt, hier in zip(contours, hierarchy[0], strict=True):
        if hier[3] != -1 or len(cnt) < 4:
            continue  # holes, and blobs too small to be a square
        area = cv2.contourArea(cnt)
        if not (min_area <= area <= max_area):
            continue
        perimeter = cv2.arcLength(cnt, True)
        # A square has perimeter^2 / area = 16; at 60 deg of tilt a 2:1 rectangle is 18.
        if not (12.0 <= perimeter * perimeter / area <= 26.0):
            continue
        poly = _quad(cnt, perimeter)
        if poly is None:
            continue
        quad = poly.reshape(4, 2).astype(np.float64)
        edges = np.linalg.norm(np.roll(quad, -1, 0) - quad, axis=1)
        # A tilted, turned square is a convex quadrilateral (a rhombus at worst), not a rectangle.
        if edges.min() <= 0 or edges.max() / edges.min() > 3.5:
            continue
        if not 0.8 <= area / max(cv2.contourArea(poly), 1e-9) <= 1.25:
            continue
        m = cv2.moments(cnt)
        if m["m00"] <= 0:
            continue
        centers.append((m["m10"] / m["m00"], m["m01"] / m["m00"]))
        # The longest edge, plus what the erosion took: about the square's side even when
        # perspective has made it a thin rhombus (sqrt(area) would then be far too small).
        sides.append(float(edges.max()) + erode_px - 1)
    return np.asarray(centers, dtype=np.float64).reshape(-1, 2), np.asarray(sides, dtype=np.float64)


def _components(centers: Array, sides: Array) -> list[list[int]]:
    """Groups of squares of like size whose centres are within two sides of each other."""
    n = len(centers)
    if n == 0:
        return []
    d = np.linalg.norm(centers[:, None, :] - centers[None, :, :], axis=2)
    s = np.maximum(sides[:, None], sides[None, :])
    ratio = np.maximum(sides[:, None], sides[None, :]) / np.minimum(sides[:, None], sides[None, :])
    # A diagonal neighbour is at |e1 + e2| <= 2 x the longest edge; a little slack for blur.
    adj = (d < 2.3 * s) & (ratio < 2.2)
    np.fill_diagonal(adj, False)
    seen = np.zeros(n, bool)
    groups = []
    for i in range(n):
        if seen[i]:
            continue
        stack, comp = [i], []
        seen[i] = True
        while stack:
            k = stack.pop()
            comp.append(k)
            for j in np.flatnonzero(adj[k] & ~seen):
                seen[j] = True
                stack.append(int(j))
        groups.append(comp)
    return groups


def _index(centers: Array) -> dict[int, tuple[int, int]] | None:
    """Lattice indices (a, b) for each square: neighbours on a chessboard's dark squares are diagonal."""
    mean = centers.mean(0)
    seed = int(np.argmin(np.linalg.norm(centers - mean, axis=1)))
    d = np.linalg.norm(centers - centers[seed], axis=1)
    # The shortest vector and the shortest one not parallel to it are a basis of a 2-D lattice
    # (Lagrange-Gauss), at 60-120 deg to each other. Seen at a grazing angle the lattice is
    # elongated and the first few neighbours can all lie along one line (u, 2u, ...): look further.
    order = np.argsort(d)[1:13]
    if len(order) < 2:
        return None
    u = centers[order[0]] - centers[seed]
    v = None
    for k in order[1:]:
        cand = centers[k] - centers[seed]
        sin = abs(u[0] * cand[1] - u[1] * cand[0]) / (np.linalg.norm(u) * np.linalg.norm(cand))
        if sin >= 0.5:
            v = cand
            break
    if v is None:
        return None
    idx: dict[int, tuple[int, int]] = {seed: (0, 0)}
    basis = {seed: (u, v)}
    taken = {(0, 0): seed}
    queue = deque([seed])
    while queue:
        p = queue.popleft()
        a, b = idx[p]
        bu, bv = basis[p]
        # Second-order steps too, so that a lost square does not cut off its neighbours.
        steps = (
            (1, 0, bu),
            (-1, 0, -bu),
            (0, 1, bv),
            (0, -1, -bv),
            (1, 1, bu + bv),
            (-1, -1, -bu - bv),
            (1, -1, bu - bv),
            (-1, 1, bv - bu),
        )
        for da, db, step in steps:
            key = (a + da, b + db)
            if key in taken:
                continue
            pred = centers[p] + step
            dist = np.linalg.norm(centers - pred, axis=1)
            j = int(np.argmin(dist))
            if dist[j] > 0.35 * np.linalg.norm(step) or j in idx:
                continue
            idx[j] = key
            taken[key] = j
            actual = centers[j] - centers[p]
            # Carry the local lattice vectors along: perspective changes them across the board.
            if db == 0:
                basis[j] = (actual * da, bv)
            elif da == 0:
                basis[j] = (bu, actual * db)
            else:
                basis[j] = (bu, bv)
            queue.append(j)
    return idx


# The lattice vectors found from nearest neighbours, in board squares: diagonal neighbours, or two
# squares along a row when a 60 deg tilt makes that closer. Any two spanning the dark squares' lattice.
_STEPS = ((1, 1), (1, -1), (2, 0), (0, 2))
_BASES = [
    (su, sv)
    for a in _STEPS
    for b in _STEPS
    for su in (a, (-a[0], -a[1]))
    for sv in (b, (-b[0], -b[1]))
    if abs(su[0] * sv[1] - su[1] * sv[0]) == 2
]


def _to_board(
    ab: NDArray[np.int64], cols: int, rows: int, min_count: int
) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]] | None:
    """Board square coordinates for lattice indices: the basis and the cols x rows window holding
    the most squares (at least ``min_count``). Returns x, y and the mask of squares inside."""
    best: tuple[int, NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]] | None = None
    n = len(ab)
    for su, sv in _BASES:
        x = ab[:, 0] * su[0] + ab[:, 1] * sv[0]
        y = ab[:, 0] * su[1] + ab[:, 1] * sv[1]
        x = x - x.min()
        y = y - y.min()
        xw, yw = int(x.max()) + 1, int(y.max()) + 1
        if xw < cols - 1 or yw < rows - 1 or xw > 3 * cols or yw > 3 * rows:
            continue
        # Squares per cols x rows window, for every window position at once (summed-area table).
        grid = np.zeros((yw + rows, xw + cols), np.int32)
        np.add.at(grid, (y, x), 1)
        if grid.max() > 1:
            continue  # two squares on one board position: not this basis
        sat = np.zeros((grid.shape[0] + 1, grid.shape[1] + 1), np.int32)
        sat[1:, 1:] = grid.cumsum(0).cumsum(1)
        ny, nx = max(1, yw - rows + 1), max(1, xw - cols + 1)
        counts = (
            sat[rows : rows + ny, cols : cols + nx]
            - sat[:ny, cols : cols + nx]
            - sat[rows : rows + ny, :nx]
            + sat[:ny, :nx]
        )
        k = int(np.argmax(counts))
        count = int(counts.flat[k])
        if count < min_count or (best is not None and count <= best[0]):
            continue
        y0, x0 = divmod(k, nx)
        inside = (x >= x0) & (x < x0 + cols) & (y >= y0) & (y < y0 + rows)
        best = (count, x - x0, y - y0, inside)
        if count == n:
            break  # every square fits: no other basis can do better
    if best is None:
        return None
    _, x, y, inside = best
    return x, y, inside


def expected_dark_squares(cols: int, rows: int) -> int:
    """Dark squares on a cols x rows board whose corner square is dark."""
    return (cols * rows + 1) // 2


def fit_board(centers: Array, sides: Array, cols: int, rows: int, max_missing: int = 2) -> BoardFit | None:
    """The board among the squares, or None. ``cols`` x ``rows`` counts squares, not inner corners.

    Up to ``max_missing`` dark squares may be lost (merged with dark ground at the board's edge,
    a shadow, a foot on the board) as long as the rest spans exactly the board.
    """
    want = expected_dark_squares(cols, rows)
    for comp in sorted(_components(centers, sides), key=len, reverse=True):
        if len(comp) < want - max_missing:
            break
        if len(comp) > 3 * want:
            continue
        idx = _index(centers[comp])
        if idx is None or len(idx) < want - max_missing:
            continue
        # Blobs the lattice walk did not reach (a dark patch touching the board) are not squares.
        keep = sorted(idx)
        members = [comp[k] for k in keep]
        c = centers[members]
        ab = np.array([idx[k] for k in keep], dtype=np.int64)
        xy = _to_board(ab, cols, rows, want - max_missing)
        if xy is None:
            continue
        x, y, inside = xy
        if int((~inside).sum()) > max_missing:
            continue  # a larger board (or a tiled floor): the window is only part of it
        x, y, c = x[inside], y[inside], c[inside]
        members = [k for k, keep_k in zip(members, inside, strict=True) if keep_k]
        if int(x.max()) + 1 != cols or int(y.max()) + 1 != rows or int(x.min()) != 0 or int(y.min()) != 0:
            continue  # the squares found do not reach every edge of the board
        if len(set(((x + y) % 2).tolist())) != 1 or (cols % 2 == 1 and rows % 2 == 1 and int((x[0] + y[0]) % 2) != 0):
            continue  # dark squares sit on one colour of the board; an odd board has dark corners
        board = np.stack([x + 0.5, y + 0.5], 1).astype(np.float64)
        H, _ = cv2.findHomography(board, c, 0)
        if H is None:
            continue
        proj = cv2.perspectiveTransform(board.reshape(-1, 1, 2), H).reshape(-1, 2)
        rms = float(np.sqrt(np.mean(np.sum((proj - c) ** 2, axis=1))))
        square = float(np.median(sides[members]))
        if rms > 0.2 * square + 0.5:
            continue
        return BoardFit(H=H, cols=cols, rows=rows, square_px=square, rms_px=rms)
    return None


# The passes of locate_board: (erosion px, threshold offset in grey levels, equalise first).
# The last one is for real photographs (tests/data/real): equalising a crop depends on what else
# is in it (a tracking ROI of a board on a dark screen lost 3 of 31 frames the whole frame found),
# and a dim board's squares lie only 5-20 levels below the local mean, where 25 lost 8 of 31
# frames that findChessboardCornersSB finds. Unequalised at 5 levels, all 31 are found.
_PASSES = ((3, 25.0, True), (5, 25.0, True), (5, 5.0, False))


def locate_board(gray: NDArray[np.uint8], cols: int, rows: int) -> BoardFit | None:
    """find_squares + fit_board; if that fails, once more with a wider dilation of the bright part
    (motion blur smears the dark squares into each other at their corners) and a lower threshold."""
    for erode_px, offset, equalize in _PASSES:
        centers, sides = find_squares(gray, erode_px=erode_px, c=offset, equalize=equalize)
        fit = fit_board(centers, sides, cols, rows)
        if fit is not None:
            return fit
    return None


def locate_board_in(work: WorkImage, cols: int, rows: int, *, enlarge: bool) -> tuple[BoardFit | None, WorkImage]:
    """:func:`locate_board` on a work image; on a miss, once more on it enlarged 2x if ``enlarge``.

    Returns the fit and the work image it is in (the enlarged one when that found it).
    """
    fit = locate_board(work.image, cols, rows)
    if fit is None and enlarge:
        work = upscaled(work)
        fit = locate_board(work.image, cols, rows)
    return fit, work


@dataclass(frozen=True, slots=True)
class LocatedBoard:
    """A board the lattice search found: its fit, in the pixels of the work image it was found in."""

    fit: BoardFit
    work: WorkImage

    def to_full(self, pts_board: Array) -> Array:
        """Board coordinates (squares), shape (n, 2), to full-frame pixels, shape (n, 2)."""
        return self.work.to_full(board_points(self.fit, pts_board))

    @property
    def square_px(self) -> float:
        """A square's side in full-frame pixels."""
        return self.fit.square_px / self.work.scale


class BoardLocator:
    """What the chessboard and contour detectors share: the lattice search, its work sizes and cost.

    ``pattern`` counts inner corners (OpenCV's patternSize). A whole frame (acquisition) is reduced
    to ``max_work_px``, a tracking ROI to ``max_roi_work_px``; a small whole frame is searched once
    more enlarged 2x on a miss (``max_upscale_work_px``). A detector's own costs beside the search:
    ``fixed_cost_ms`` per call and ``refine_cost_ms`` for its corner refinement.
    """

    name: str
    fixed_cost_ms = 0.0

    def __init__(
        self,
        pattern: tuple[int, int] = (8, 6),
        *,
        max_work_px: int = 1_000_000,
        max_roi_work_px: int = 700_000,
        max_upscale_work_px: int = 400_000,
        cpu_factor: float = 1.0,
    ) -> None:
        self.pattern = (int(pattern[0]), int(pattern[1]))
        self.cols, self.rows = self.pattern[0] + 1, self.pattern[1] + 1  # squares
        self.max_work_px = int(max_work_px)
        self.max_roi_work_px = int(max_roi_work_px)
        self.max_upscale_work_px = int(max_upscale_work_px)
        self.cpu_factor = float(cpu_factor)
        self.refine_cost_ms = 0.0

    def cost_ms(self, width_px: int, height_px: int) -> float:
        """The worst case (p99) of a call on a region this size, on this machine."""
        search_ms, resize_ms = self._search_cost_ms(width_px, height_px)
        return self.cpu_factor * (self.fixed_cost_ms + search_ms + resize_ms + self.refine_cost_ms)

    def _cap(self, whole_frame: bool) -> int:
        # The whole frame is an acquisition (reduced scale); a smaller region is a tracking ROI.
        return self.max_work_px if whole_frame else self.max_roi_work_px

    def _search_cost_ms(self, width_px: int, height_px: int) -> tuple[float, float]:
        """The lattice search's worst case on a region this size and its reduction's, before ``cpu_factor``."""
        area = width_px * height_px
        cap = self._cap(area >= 1_500_000)
        work = min(area, cap)
        resize = _COST_MS_PER_MPX_RESIZE * area / 1e6 if area > cap else 0.0
        if may_enlarge(area >= 1_500_000, work, self.max_upscale_work_px):
            resize += _COST_MS_PER_MPX * 4 * work / 1e6  # the enlarged retry on a miss
        return _COST_MS_PER_MPX * work / 1e6, resize

    def locate(self, gray: Gray, roi: Roi | None) -> LocatedBoard | None:
        """The board in ``roi`` (the whole frame if None), or None."""
        work = cut(gray, roi, self._cap(roi is None))
        if work is None:
            return None
        enlarge = may_enlarge(roi is None, work.image.size, self.max_upscale_work_px)
        fit, work = locate_board_in(work, self.cols, self.rows, enlarge=enlarge)
        return None if fit is None else LocatedBoard(fit, work)

    def board_detection(self, t_ns: int, center_px: Array, corners_px: Array, quality: float) -> Detection:
        """The board found: its centre and its four outer corners (put in image order), in pixels."""
        return Detection(
            t_ns=t_ns,
            center_px=(float(center_px[0]), float(center_px[1])),
            corners_px=tuple((float(u), float(v)) for u, v in order_image_corners(corners_px)),
            marker_id=None,
            quality=quality,
            detector=self.name,
        )


def board_points(fit: BoardFit, pts_board: Array) -> Array:
    """Board coordinates (squares), shape (n, 2), to the fit's image pixels, shape (n, 2)."""
    p = np.asarray(pts_board, dtype=np.float64).reshape(-1, 1, 2)
    return cv2.perspectiveTransform(p, fit.H).reshape(-1, 2)


def outer_corners(cols: int, rows: int) -> Array:
    return np.array([[0.0, 0.0], [cols, 0.0], [cols, rows], [0.0, rows]])


def inner_corners(cols: int, rows: int) -> Array:
    """Inner corners in board coordinates, row-major, shape ((cols-1)*(rows-1), 2)."""
    jj, ii = np.mgrid[1:rows, 1:cols]
    return np.stack([ii.ravel(), jj.ravel()], 1).astype(np.float64)


def order_image_corners(corners_px: Array) -> Array:
    """Four corners reordered clockwise in the image, starting with the one nearest the top-left."""
    c = np.asarray(corners_px, dtype=np.float64).reshape(4, 2)
    m = c.mean(0)
    ang = np.arctan2(c[:, 1] - m[1], c[:, 0] - m[0])
    c = c[np.argsort(ang)]  # increasing angle with v down = clockwise on screen
    start = int(np.argmin(c[:, 0] + c[:, 1]))
    return np.roll(c, -start, axis=0)
