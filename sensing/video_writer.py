"""Lossless 8-bit video files (grey or colour) that OpenCV reads back bit-exactly.

Frames are written as 8-bit grey, or 8-bit BGR colour when they have
three channels, with the FFV1 codec (lossless) in a Matroska (``.mkv``)
or AVI (``.avi``) container through ``cv2.VideoWriter``.  Float frames
are rounded to the nearest grey level and clipped to 0..255 first (that
quantisation is the only loss: at most 0.5 grey level, RMS 0.29;
integral frames come back exactly).  OpenCV decodes grey files as 3 equal
BGR channels; channel 0 is the grey frame.  OpenCV's FFmpeg writer
silently crops an odd width or height to even, so odd frame sizes are
refused by :func:`write_video`; :func:`pad_to_even` repeats the last row
or column for writers that crop back on reading.
"""

from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np

__all__ = ["LOSSLESS_FOURCC", "VIDEO_SUFFIXES", "to_uint8", "pad_to_even", "write_video", "read_back_uint8",
           "verify_lossless"]

_log = logging.getLogger(__name__)

#: the lossless codec used for every file
LOSSLESS_FOURCC = "FFV1"
#: containers that carry it
VIDEO_SUFFIXES = (".mkv", ".avi")


def to_uint8(frames: np.ndarray) -> np.ndarray:
    """Round and clip grey levels to uint8.

    Parameters
    ----------
    frames : ndarray, shape (n, rows, cols), (rows, cols) or either with a trailing channel axis of 3
        Grey (or BGR) levels 0..255 (any real dtype; uint8 passes unchanged).
    """
    frames = np.asarray(frames)
    if frames.dtype == np.uint8:
        return frames
    if not np.all(np.isfinite(frames)):
        raise ValueError("video frames contain NaN or infinite values")
    return np.clip(np.rint(frames), 0, 255).astype(np.uint8)


def pad_to_even(video: np.ndarray) -> np.ndarray:
    """Repeat the last row and/or column so both frame sides are even.

    Parameters
    ----------
    video : ndarray, shape (n, rows, cols) or (n, rows, cols, 3)

    Returns
    -------
    ndarray
        ``video`` itself when both sides are even, else a padded copy of shape
        (n, rows + rows % 2, cols + cols % 2[, 3]); crop ``[:, :rows, :cols]`` to undo.
    """
    video = np.asarray(video)
    rows, cols = video.shape[1:3]
    if rows % 2 == 0 and cols % 2 == 0:
        return video
    pad = [(0, 0), (0, rows % 2), (0, cols % 2)] + [(0, 0)] * (video.ndim - 3)
    return np.pad(video, pad, mode="edge")


def _is_colour(video: np.ndarray) -> bool:
    return video.ndim == 4 and video.shape[3] == 3


def write_video(path: str | Path, video: np.ndarray, fps: float) -> Path:
    """Write a grey or colour video losslessly (FFV1).

    Parameters
    ----------
    path : str or Path
        Ends in ``.mkv`` or ``.avi``; its folder must exist.
    video : ndarray, shape (n, rows, cols) grey or (n, rows, cols, 3) BGR colour
        Levels 0..255, float (rounded) or uint8; rows and cols even.
    fps : float
        Frame rate stored in the file, Hz.

    Returns
    -------
    Path
        The file written.

    Raises
    ------
    ValueError
        For a bad suffix, shape (odd sizes included) or fps.
    OSError
        When OpenCV cannot open the file for writing.
    """
    path = Path(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"{path}: video files end in {' or '.join(VIDEO_SUFFIXES)}")
    video = np.asarray(video)
    colour = _is_colour(video)
    if (video.ndim != 3 and not colour) or video.shape[0] < 1 or min(video.shape[1:3]) < 2:
        raise ValueError(f"video must have shape (n, rows, cols) or (n, rows, cols, 3), got {video.shape}")
    if video.shape[1] % 2 or video.shape[2] % 2:
        raise ValueError(
            f"{path}: frame size {video.shape[2]}x{video.shape[1]} must be even in both directions "
            "(OpenCV's FFV1 writer would crop it)"
        )
    if not fps > 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    frames = to_uint8(video)
    rows, cols = frames.shape[1:3]
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*LOSSLESS_FOURCC), float(fps), (cols, rows), colour)
    if not writer.isOpened():
        raise OSError(f"{path}: cannot open a {LOSSLESS_FOURCC} video writer (is the folder writable?)")
    try:
        for frame in frames:
            writer.write(np.ascontiguousarray(frame))
    finally:
        writer.release()
    _log.debug("wrote %s: %d frames %dx%d at %.3f fps", path, len(frames), cols, rows, fps)
    return path


def read_back_uint8(path: str | Path, *, colour: bool = False) -> np.ndarray:
    """Decode a file written by :func:`write_video`; shape (n, rows, cols), uint8.

    With ``colour`` the BGR frames come back whole, shape (n, rows, cols, 3).

    Raises
    ------
    OSError
        When OpenCV cannot open or decode it.
    """
    capture = cv2.VideoCapture(str(path))
    if not capture.isOpened():
        raise OSError(f"{path}: OpenCV cannot open this video")
    frames = []
    try:
        while True:
            ok, image = capture.read()
            if not ok:
                break
            if colour:
                frames.append(image if image.ndim == 3 else np.repeat(image[..., None], 3, axis=2))
            else:
                frames.append(image[..., 0] if image.ndim == 3 else image)
    finally:
        capture.release()
    if not frames:
        raise OSError(f"{path}: no frames could be decoded")
    return np.stack(frames)


def verify_lossless(path: str | Path, video: np.ndarray) -> None:
    """Check that the file decodes to exactly ``to_uint8(video)``.

    Raises
    ------
    OSError
        Naming the first frame that differs (or the frame count).
    """
    expected = to_uint8(video)
    decoded = read_back_uint8(path, colour=_is_colour(expected))
    if decoded.shape != expected.shape:
        raise OSError(f"{path}: decoded {decoded.shape}, wrote {expected.shape}")
    bad = np.nonzero(np.any(decoded != expected, axis=tuple(range(1, expected.ndim))))[0]
    if bad.size:
        raise OSError(f"{path}: frame {bad[0]} does not decode bit-exactly")
