"""Image files from the user, decoded only once their header says they fit in memory.

The size is read from the header (Pillow) before ``cv2.imread`` allocates anything: a PNG of a
few hundred kB can decode to gigabytes (docs/faults.md).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from numpy.typing import NDArray

from pbvs_companion.errors import InputError
from pbvs_companion.files import FileError, check_input_file

# A 108 MP phone photo is 12000 x 9000; the detectors work on 4 Mpx of it.
MAX_IMAGE_PIXELS = 120_000_000
MAX_IMAGE_BYTES = 512 * 1024 * 1024


def image_size(path: str | Path) -> tuple[int, int] | None:
    """(width, height) from the file's header, or None if Pillow does not know the format."""
    from PIL import Image, UnidentifiedImageError

    limit, Image.MAX_IMAGE_PIXELS = Image.MAX_IMAGE_PIXELS, None  # the size is all we ask: ours decides
    try:
        with Image.open(path) as image:
            return image.size
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError):
        return None
    finally:
        Image.MAX_IMAGE_PIXELS = limit


def read_gray(path: str | Path, max_pixels: int = MAX_IMAGE_PIXELS) -> NDArray[np.uint8]:
    """The image as 8-bit grey (EXIF orientation applied, as viewers show it); InputError otherwise."""
    try:
        check_input_file(path, MAX_IMAGE_BYTES)
    except FileError as exc:
        raise InputError(f"cannot read image {str(path)!r}: {exc.reason}") from None
    size = image_size(path)
    if size is not None and size[0] * size[1] > max_pixels:
        raise InputError(
            f"image {str(path)!r} is {size[0]}x{size[1]}: more than {max_pixels / 1e6:.0f} Mpx, not decoded"
        )
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_SILENT)  # our one line says it
    try:
        gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    except cv2.error as exc:
        raise InputError(f"cannot decode image {str(path)!r}: {exc.err or exc}") from None
    finally:
        cv2.utils.logging.setLogLevel(level)
    if gray is None or gray.size == 0:
        raise InputError(f"cannot read image {str(path)!r}: not an image OpenCV decodes")
    return gray


__all__ = ["MAX_IMAGE_PIXELS", "image_size", "read_gray"]
