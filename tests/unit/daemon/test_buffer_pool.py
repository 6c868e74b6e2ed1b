"""Frame buffers reused only once nothing holds them (daemon/frames.BufferPool): the reader's
retrieve and the 960x540 rung's averaging write into a pooled array (docs/performance.md)."""

from __future__ import annotations

import itertools
import threading

import cv2
import numpy as np

from pbvs_companion.daemon.frames import BufferPool
from pbvs_companion.daemon.sources.opencv import open_file


def test_an_array_is_handed_out_again_only_when_nothing_else_holds_it():
    pool = BufferPool(size=2)
    made = np.zeros((4, 6), np.uint8)
    pool.keep(made)
    assert pool.take((4, 6)) is None  # the caller's own name still holds it
    del made
    first = pool.take((4, 6))
    assert first is not None
    assert pool.take((4, 6)) is None  # handed out and held
    view = first[1:, 2:]
    del first
    assert pool.take((4, 6)) is None  # a view holds its base
    del view
    assert pool.take((4, 6)) is not None
    assert pool.take((5, 6)) is None  # no array of that shape


def test_the_pool_forgets_its_oldest_array_beyond_its_size():
    pool = BufferPool(size=2)
    for k in range(3):
        pool.keep(np.full((2, 2), k, np.uint8))
    first = pool.take((2, 2))
    assert first is not None
    assert int(first[0, 0]) == 1  # array 0 was forgotten
    second = pool.take((2, 2))  # ``first`` is held now
    assert second is not None
    assert int(second[0, 0]) == 2


def test_frames_read_from_a_file_keep_their_pixels_while_later_ones_are_read(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30.0, (64, 48), isColor=False)
    assert writer.isOpened()
    for k in range(8):
        writer.write(np.full((48, 64), 20 + 25 * k, np.uint8))
    writer.release()
    reader = open_file(str(path), pace=False)
    stop = threading.Event()
    try:
        held = [reader.read(stop) for _ in range(8)]
    finally:
        reader.close()
    levels = [round(float(raw.image.mean())) for raw in held if raw is not None]
    # Each frame its own level (MJPEG, and the luma range, may shift each by a few counts).
    assert len(levels) == 8
    assert all(b - a > 15 for a, b in itertools.pairwise(levels))
    assert len({id(raw.image) for raw in held if raw is not None}) == 8


def test_the_reader_writes_into_a_frame_it_has_let_go():
    path_frames = 6
    reader_images = []

    class Capture:
        """Like cv2.VideoCapture.retrieve: into the array passed where its size fits."""

        def __init__(self) -> None:
            self.n = 0

        def grab(self) -> bool:
            self.n += 1
            return self.n <= path_frames

        def retrieve(self, image=None):
            if image is None or image.shape != (48, 64):
                image = np.empty((48, 64), np.uint8)
            image[:] = self.n
            return True, image

        def get(self, prop):
            return 0.0

        def release(self) -> None:
            pass

    from pbvs_companion.daemon.sources.opencv import CvReader

    reader = CvReader(Capture(), "arrival")
    stop = threading.Event()
    for _ in range(path_frames):
        raw = reader.read(stop)
        assert raw is not None
        reader_images.append(id(raw.image))
        del raw  # the daemon is done with it
    # After the first frame (the log-level dance) the same array serves every frame.
    assert len(set(reader_images[1:])) == 1
