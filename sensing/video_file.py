"""Reading videos from files with OpenCV: ``read_video`` and ``VideoFileSource``.

Frames come out as grey ``(rows, cols)`` float32 levels 0..255: colour is
converted to grey and 16-bit samples are scaled to 0..255, each with a
logged note.  The frame rate comes from the container unless given; a
container rate that is missing, not positive, not finite or above
:data:`MAX_CONTAINER_FPS` (what OpenCV reports when the container has none:
25 Hz invented by the demuxer for a y4m ``F0:0`` header, or a time base
such as 1000 or 90000) is refused unless the rate is given.  A file that
yields fewer frames than its container lists (truncated, damaged) is a
logged warning with both counts, or an error with ``strict``.

An 8-bit grey stream (the FFV1 files :mod:`palpate.sensing.video_writer`
writes) is decoded as grey: OpenCV hands over its plane without expanding
it to three BGR channels, and :func:`read_video` casts each frame once into
one preallocated ``(n, rows, cols)`` float32 array.  FFmpeg decodes the
FFV1 files OpenCV writes on one core whatever its thread count (measured:
the same CPU/wall ratio with 1, 2 or 4 threads; a frame follows from the
one before until the next key frame), so a long one is decoded in two
halves at once: a second capture seeks to the middle and fills the second
half while the first is read.  The halves are joined only when the first
half's own decode of the middle frame equals the second half's first frame,
pixel for pixel and in its timestamp; otherwise the first half reads on,
as if there had been no second one.
"""

from __future__ import annotations

import logging
import math
import os
import threading
from pathlib import Path

import cv2
import numpy as np

from palpate.sensing.base import Frame
from palpate.sensing.errors import SourceError, VideoFileError

__all__ = ["GREY8_PIXEL_FORMAT", "MAX_CONTAINER_FPS", "read_video", "VideoFileSource", "to_grey_float"]

log = logging.getLogger(__name__)

#: highest container frame rate taken as a frame rate, Hz (above it, it is a time base)
MAX_CONTAINER_FPS = 1000.0
#: codec pixel format (a fourcc) of 8-bit grey streams: OpenCV gives these as (rows, cols) uint8 when not asked to
#: convert to BGR, which saves the grey -> BGR expansion and the three-channel check of every frame (other formats,
#: e.g. I420, would come as their first plane alone, so they stay converted)
GREY8_PIXEL_FORMAT = "Y800"
#: most bytes preallocated for frames from the container's count before they are decoded (the count is an
#: estimate; beyond this the array grows as frames come, so an absurd count cannot reserve absurd memory)
MAX_PREALLOCATED_BYTES = 2 << 30
#: fewest frames decoded in two halves at once: OpenCV's seek decodes 16 to 28 frames before the one asked for
#: (16 back, then from the key frame before that; OpenCV's FFV1 writer puts one every 12 frames), so a short clip
#: would spend more on that than the second core saves
MIN_SPLIT_FRAMES = 96
#: frames the second half decodes beyond its own because of the seek (the mean of 16..28): the first half takes
#: this many more frames so that both end together
SEEK_LEAD_FRAMES = 22
_Y4M_MAGIC = b"YUV4MPEG2 "


def _y4m_rate(path: Path) -> float | None:
    """The frame rate in a YUV4MPEG2 header (``F30000:1001``), Hz; None when absent or not positive.

    OpenCV's demuxer replaces a missing or zero rate with 25 Hz, so a y4m
    file's own header is read instead.
    """
    with open(path, "rb") as fh:
        header = fh.readline(4096)
    for token in header[len(_Y4M_MAGIC):].split():
        if token.startswith(b"F"):
            try:
                num, den = (int(v) for v in token[1:].split(b":"))
            except ValueError:
                return None
            return num / den if num > 0 and den > 0 else None
    return None


def _is_y4m(path: Path) -> bool:
    with open(path, "rb") as fh:
        return fh.read(len(_Y4M_MAGIC)) == _Y4M_MAGIC


def _container_fps(capture: cv2.VideoCapture, path: Path) -> tuple[float | None, str]:
    """The container's frame rate in Hz if it is believable (else None), and what it said."""
    if _is_y4m(path):
        rate = _y4m_rate(path)
        if rate is None:
            return None, "the y4m header gives no rate above 0"
    else:
        rate = float(capture.get(cv2.CAP_PROP_FPS) or 0.0)
    if not math.isfinite(rate) or rate <= 0:
        return None, f"it reports {rate:g} fps"
    if rate > MAX_CONTAINER_FPS:
        return None, f"it reports {rate:g} fps, above {MAX_CONTAINER_FPS:g} (a time base, not a frame rate)"
    return rate, f"{rate:g} Hz"


def _decodes_grey8(capture: cv2.VideoCapture) -> bool:
    """Whether the stream is 8-bit grey; if so, ``capture`` is set to hand over its plane unconverted."""
    code = int(capture.get(cv2.CAP_PROP_CODEC_PIXEL_FORMAT) or 0)
    if not 0 < code < 1 << 32 or code.to_bytes(4, "little") != GREY8_PIXEL_FORMAT.encode("ascii"):
        return False
    return bool(capture.set(cv2.CAP_PROP_CONVERT_RGB, 0))


def to_grey_float(image: np.ndarray, *, source: str = "video") -> tuple[np.ndarray, list[str]]:
    """One decoded image as grey float32 0..255, and notes on what was converted.

    Parameters
    ----------
    image : ndarray, shape (rows, cols) or (rows, cols, 3|4)
        uint8, uint16 or float (BGR order for colour, as OpenCV decodes).
    source : str
        Name used in messages.
    """
    notes = []
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[..., 0]
    if img.ndim == 3:
        if img.shape[2] >= 3 and np.array_equal(img[..., 0], img[..., 1]) and np.array_equal(img[..., 0], img[..., 2]):
            img = img[..., 0]  # grey stored in three equal channels (e.g. FFV1 as OpenCV decodes it): nothing to say
        else:
            code = cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY
            img = cv2.cvtColor(img, code)
            notes.append("colour frames converted to grey")
    if img.ndim != 2:
        raise VideoFileError(f"{source}: frames of shape {image.shape} are not images")
    if img.dtype == np.uint16:
        notes.append("16-bit frames scaled to 0..255 float")
        return img.astype(np.float32) * np.float32(255.0 / 65535.0), notes
    return img.astype(np.float32), notes


class VideoFileSource:
    """A :class:`palpate.sensing.base.FrameSource` reading a video file.

    Parameters
    ----------
    path : str or Path
    fps : float, optional
        Overrides the container's frame rate (Hz); timestamps are ``index / fps``.

    Attributes
    ----------
    frame_count : int or None
        Frames the container lists, once open (None when it does not say).
    grey_stream : bool
        Whether the stream is 8-bit grey, decoded without a BGR conversion (once open).
    """

    def __init__(self, path: str | Path, *, fps: float | None = None) -> None:
        self.path = Path(path)
        self._fps_override = fps
        self.fps = float(fps) if fps is not None else math.nan
        self.frame_count: int | None = None
        self.grey_stream = False
        self._capture: cv2.VideoCapture | None = None
        self._buffer: np.ndarray | None = None  # a grey stream's frames are decoded into it, one after another
        self._index = 0
        self._noted: set[str] = set()

    def open(self) -> None:
        """Open the file; VideoFileError when it is missing or cannot be decoded."""
        if not self.path.is_file():
            raise VideoFileError(f"{self.path}: no such video file")
        capture = cv2.VideoCapture(str(self.path))
        if not capture.isOpened():
            raise VideoFileError(f"{self.path}: cannot be opened as a video")
        capture.set(cv2.CAP_PROP_CONVERT_RGB, 1)
        try:
            container_fps, said = _container_fps(capture, self.path)
        except OSError as exc:
            capture.release()
            raise VideoFileError(f"{self.path}: cannot be read ({exc.strerror or exc})") from None
        count = capture.get(cv2.CAP_PROP_FRAME_COUNT)
        self.frame_count = int(count) if math.isfinite(count) and count >= 1 else None
        if self._fps_override is not None:
            if not (math.isfinite(self._fps_override) and self._fps_override > 0):
                capture.release()
                raise VideoFileError(f"{self.path}: fps must be > 0, got {self._fps_override}")
            if container_fps is not None and abs(container_fps - self._fps_override) > 1e-6:
                log.info("%s: container says %.3f fps, using %.3f", self.path, container_fps, self._fps_override)
        elif container_fps is None:
            capture.release()
            raise VideoFileError(f"{self.path}: the container gives no usable frame rate ({said}); "
                                 "give the frame rate (--fps)")
        else:
            self.fps = container_fps
        self.grey_stream = _decodes_grey8(capture)
        self._capture = capture
        self._buffer = None
        self._index = 0

    def read(self) -> Frame:
        """The next frame; EOFError at the end, SourceError when not open."""
        image = self.read_grey()
        grey = self.to_grey(image)  # a new float32 array: a grey stream's buffer is reused
        index = self._index - 1
        return Frame(index=index, t=index / self.fps, image=grey)

    def read_grey(self) -> np.ndarray:
        """The next image as decoded, before :func:`to_grey_float`.

        Returns
        -------
        ndarray, shape (rows, cols) uint8 for a grey stream, else as OpenCV decodes it
            A grey stream's image is a buffer the next call overwrites: copy
            what is kept.

        Raises
        ------
        EOFError
            At the end of the video.
        SourceError
            When not open.
        """
        if self._capture is None:
            raise SourceError(f"{self.path}: read() before open()")
        if self.grey_stream:
            ok, image = self._capture.read(self._buffer)
            self._buffer = image if ok and image is not None and image.dtype == np.uint8 else None
        else:
            ok, image = self._capture.read()
        if not ok or image is None:
            raise EOFError(f"{self.path}: end of video after {self._index} frames")
        self._index += 1
        return image

    def to_grey(self, image: np.ndarray) -> np.ndarray:
        """:func:`to_grey_float` of an image :meth:`read_grey` gave, each kind of conversion logged once per file."""
        grey, notes = to_grey_float(image, source=str(self.path))
        for note in notes:
            if note not in self._noted:
                self._noted.add(note)
                log.warning("%s: %s", self.path, note)
        return grey

    def close(self) -> None:
        if self._capture is not None:
            self._capture.release()
            self._capture = None
            self._buffer = None

    def __enter__(self) -> VideoFileSource:
        self.open()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_video(
    path: str | Path, *, fps: float | None = None, max_frames: int | None = None, scale: float = 1.0,
    strict: bool = False,
) -> tuple[np.ndarray, float]:
    """All frames of a video file as a grey ``(n, rows, cols)`` float32 array and its fps.

    Parameters
    ----------
    path : str or Path
    fps : float, optional
        Overrides the container's frame rate, Hz.
    max_frames : int, optional
        Stop after this many frames.
    scale : float
        Resize factor applied to every frame while reading, 0 < scale <= 1:
        each frame becomes ``round(cols * scale) x round(rows * scale)`` px by
        area averaging (``cv2.INTER_AREA``), and everything computed from the
        returned frames is in their px.  To analyse at reduced resolution but
        report in px of the file, read at 1 and set
        ``AnalysisSettings.analysis_scale`` (the same resize, done by
        perception, which converts its results back); this is what
        ``palpate analyze --analysis-scale`` does.  Reading resized only saves
        memory for long, large clips.
    strict : bool
        A file that ends before the frame count its container lists is an
        error instead of a logged warning (both name the counts).

    Returns
    -------
    video : ndarray, shape (n, rows, cols), float32
        Grey levels 0..255.
    fps : float
        Hz.

    Raises
    ------
    VideoFileError
        Missing or undecodable file, a file with no frames, no usable frame
        rate and none given, or (``strict``) fewer frames than the container
        lists (a user error, exit code 2).
    """
    if not 0 < scale <= 1:
        raise VideoFileError(f"{path}: scale must be in (0, 1], got {scale}")
    with VideoFileSource(path, fps=fps) as source:
        limit = _split_limit(source, max_frames, scale)
        if limit is None:
            video = _decode_all(source, max_frames, scale)
        else:
            video = _decode_in_halves(source, limit, max_frames)
        rate = source.fps
        listed = source.frame_count
    if video is None:
        raise VideoFileError(f"{path}: the video has no frames")
    wanted = listed if max_frames is None or listed is None else min(listed, max_frames)
    if wanted is not None and len(video) < wanted:
        message = (f"{path}: read {len(video)} of the {listed} frames the container lists "
                   "(truncated or damaged file?)")
        if strict:
            raise VideoFileError(message)
        log.warning("%s", message)
    return video, rate


def _decode_all(source: VideoFileSource, max_frames: int | None, scale: float,
                video: np.ndarray | None = None, count: int = 0) -> np.ndarray | None:
    """Every frame of an open ``source`` (at most ``max_frames``) in one float32 array; None when it has none.

    The array is allocated once for the frames the container lists (each
    frame is cast into it, the one conversion) and doubled when the file
    holds more.  ``video`` and ``count`` continue a decode: its first
    ``count`` frames are kept and ``source`` is at frame ``count``.
    """
    while max_frames is None or count < max_frames:
        try:
            image = source.read_grey()
        except EOFError:
            break
        if not source.grey_stream:
            image = source.to_grey(image)
        if scale != 1.0:
            size = (max(1, round(image.shape[1] * scale)), max(1, round(image.shape[0] * scale)))
            image = cv2.resize(image.astype(np.float32, copy=False), size, interpolation=cv2.INTER_AREA)
        if video is None:
            video = np.empty((_initial_capacity(source.frame_count, max_frames, image.shape), *image.shape),
                             np.float32)
        elif image.shape != video.shape[1:]:
            raise VideoFileError(f"{source.path}: frame {count} is {image.shape[1]}x{image.shape[0]} px, "
                                 f"the first was {video.shape[2]}x{video.shape[1]}")
        if count == len(video):
            grown = np.empty((2 * count, *video.shape[1:]), np.float32)
            grown[:count] = video
            video = grown
        video[count] = image
        count += 1
    return None if video is None else video[:count]


def _initial_capacity(listed: int | None, max_frames: int | None, shape: tuple[int, ...]) -> int:
    """Frames to allocate before decoding: what the container lists (at most ``max_frames``), within a budget."""
    wanted = listed if listed is not None else 1
    if max_frames is not None:
        wanted = min(wanted, max_frames) if listed is not None else max_frames
    budget = max(1, MAX_PREALLOCATED_BYTES // (4 * int(np.prod(shape))))
    return max(1, min(wanted, budget))


def _split_limit(source: VideoFileSource, max_frames: int | None, scale: float) -> int | None:
    """Frames to decode in two halves at once (the listed ones, at most ``max_frames``); None: decode in one go."""
    listed = source.frame_count
    if not source.grey_stream or scale != 1.0 or listed is None or (os.cpu_count() or 1) < 2:
        return None
    limit = listed if max_frames is None else min(listed, max_frames)
    capture = source._capture
    frame_bytes = 4 * int(capture.get(cv2.CAP_PROP_FRAME_WIDTH)) * int(capture.get(cv2.CAP_PROP_FRAME_HEIGHT))
    if limit < MIN_SPLIT_FRAMES or limit * frame_bytes > MAX_PREALLOCATED_BYTES:
        return None
    return limit


class _SecondHalf(threading.Thread):
    """Decodes frames ``start``.. of a grey stream with its own capture into ``video[start:limit]`` (a thread).

    Past ``limit`` (the container's count was low) it keeps the frames in
    ``extra`` when ``to_end``.  ``first_ms`` is its first frame's timestamp
    (ms); ``count`` the frames it put in ``video``; ``failed`` says why it
    gave up (then nothing it decoded is used).
    """

    def __init__(self, path: Path, start: int, video: np.ndarray, limit: int, to_end: bool) -> None:
        super().__init__(name="palpate-decode-second-half", daemon=True)
        self.path, self.start_frame, self.video, self.limit, self.to_end = path, start, video, limit, to_end
        self.first_ms = math.nan
        self.count = 0
        self.extra: list[np.ndarray] = []
        self.failed: str | None = None

    def run(self) -> None:
        capture = cv2.VideoCapture(str(self.path))
        try:
            if not capture.isOpened() or not _decodes_grey8(capture):
                self.failed = "a second capture is not a grey stream"
                return
            if not capture.set(cv2.CAP_PROP_POS_FRAMES, self.start_frame):
                self.failed = "cannot seek"
                return
            buffer = None
            while self.to_end or self.start_frame + self.count < self.limit:
                ok, buffer = capture.read(buffer)
                if not ok or buffer is None:
                    break
                if buffer.dtype != np.uint8 or buffer.shape != self.video.shape[1:]:
                    self.failed = f"frame of shape {buffer.shape} {buffer.dtype}"
                    return
                if self.count == 0 and not self.extra:
                    self.first_ms = float(capture.get(cv2.CAP_PROP_POS_MSEC))
                index = self.start_frame + self.count
                if index < self.limit:
                    self.video[index] = buffer
                    self.count += 1
                else:
                    self.extra.append(buffer.astype(np.float32))
        except cv2.error as exc:
            self.failed = f"OpenCV: {exc}"
        finally:
            capture.release()


def _decode_in_halves(source: VideoFileSource, limit: int, max_frames: int | None) -> np.ndarray | None:
    """The frames of an open grey ``source`` (``limit`` of them listed, ``max_frames`` at most), two halves at once.

    Returns
    -------
    ndarray, shape (n, rows, cols), float32, or None when the file has no frames
        Exactly the frames :func:`_decode_all` gives: the halves are joined
        only when the first half's frame ``split`` equals the second half's
        first one (pixels and timestamp > 0); else the first half reads on.
    """
    try:
        first = source.read_grey()
    except EOFError:
        return None
    video = np.empty((limit, *first.shape), np.float32)
    video[0] = first
    split = min(limit - 1, (limit + SEEK_LEAD_FRAMES) // 2)
    second = _SecondHalf(source.path, split, video, limit, to_end=max_frames is None or max_frames > limit)
    second.start()
    count, boundary, boundary_ms = 1, None, math.nan
    try:
        while count <= split:
            try:
                image = source.read_grey()
            except EOFError:
                break
            if image.shape != video.shape[1:]:
                raise VideoFileError(f"{source.path}: frame {count} is {image.shape[1]}x{image.shape[0]} px, "
                                     f"the first was {video.shape[2]}x{video.shape[1]}")
            if count < split:
                video[count] = image
            else:
                boundary = image.astype(np.float32)
                boundary_ms = float(source._capture.get(cv2.CAP_PROP_POS_MSEC))
            count += 1
    finally:
        second.join()
    if boundary is None:  # the file ended before the middle: the first half holds every frame
        return video[:count]
    if (second.failed is None and second.count > 0 and boundary_ms > 0 and second.first_ms == boundary_ms
            and np.array_equal(video[split], boundary)):
        joined = video[:split + second.count]
        if second.extra:  # the container listed too few frames
            joined = np.concatenate([joined, np.stack(second.extra)])
        return joined if max_frames is None else joined[:max_frames]
    log.info("%s: the second half decoded apart does not start on frame %d (%s); reading on in one go",
             source.path, split, second.failed or "a different frame")
    video[split] = boundary
    return _decode_all(source, max_frames, 1.0, video, split + 1)
