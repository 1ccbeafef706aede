"""A short magnified clip for a page: the recorded frames beside the matched-filtered (amplified) ones.

The clip is a sequence of lossless PNG frames, each the raw frame (left) and
the filtered frame at gain G (right) on one grey scale, that the page
shows one after the other.  PNG rather than a video stream: every browser
decodes it without proprietary codecs, it is lossless (a lossy codec's
4:2:0 chroma and quantisation blur the sub-pixel motion the filter makes
visible), and each frame can be checked on its own.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from palpate.perception.matched_filter import FilterSettings, filtered_video
from palpate.perception.pipeline import AnalysisResult

__all__ = ["ClipFrames", "magnified_clip", "MAX_CLIP_FRAMES", "MAX_CLIP_WIDTH_PX", "CLIP_CYCLES"]

#: whole stimulus cycles the clip shows (two: the squeeze and its repeat), at most MAX_CLIP_FRAMES frames
CLIP_CYCLES = 2
#: a page of ~60 PNG frames stays under a few MB even for 640x480 recordings
MAX_CLIP_FRAMES = 60
#: width of one clip frame (raw and filtered side by side), px: larger frames are area-averaged down
MAX_CLIP_WIDTH_PX = 640
#: playback is at the recording's frame rate up to this (a 120 fps clip plays at a quarter speed or so)
MAX_PLAYBACK_FPS = 30.0
#: the filtered half is shown at least at this gain (as Fig. 6's last panel): at G = 1 the filter keeps the
#: motion as it is, and the clip would show nothing the raw half does not
MIN_SHOWN_GAIN = 4.0
#: the grey scale both halves share: these percentiles of the raw frames map to 0 and 255
GREY_PERCENTILES = (0.5, 99.5)


@dataclass(frozen=True)
class ClipFrames:
    """PNG frames of a clip and how to play them.

    Attributes
    ----------
    png : list of bytes
        One PNG per frame (grey, raw left, filtered right).
    interval_ms : float
        Time between frames on the page, ms.
    size : (int, int)
        Width and height of each frame, px.
    gain : float
        The motion gain G of the filtered half (the analysis's, at least MIN_SHOWN_GAIN).
    """

    png: list[bytes]
    interval_ms: float
    size: tuple[int, int]
    gain: float


def magnified_clip(result: AnalysisResult, fps: float | None = None, settings_filter: FilterSettings | None = None,
                   ) -> ClipFrames:
    """The first ``CLIP_CYCLES`` cycles of the analysis, raw beside filtered, as PNG frames.

    Parameters
    ----------
    result : AnalysisResult
        ``video`` (n, rows, cols) and ``filtered_video`` (n, rows, cols) of one analysis (only the clip's
        first frames of it are synthesised).
    fps : float, optional
        Frame rate of the recording, Hz (playback is at it, capped at MAX_PLAYBACK_FPS); default 15.
    settings_filter : FilterSettings, optional
        The analysis's filter: when its gain was under MIN_SHOWN_GAIN the prepared video is filtered
        again at MIN_SHOWN_GAIN for the clip (default: Table I values).
    """
    raw = np.asarray(result.video, np.float32)
    source = result.filtered_video
    gain = float(result.gain)
    if gain < MIN_SHOWN_GAIN:
        gain = MIN_SHOWN_GAIN
        source = filtered_video(np.asarray(result.prepared, np.float32), result.period_frames,
                                settings_filter or FilterSettings(), gain=gain)
    count = min(len(raw), source.shape[0], MAX_CLIP_FRAMES, max(2, int(round(CLIP_CYCLES * result.period_frames))))
    filtered = source.first_frames(count)  # the clip's frames only
    lo, hi = np.percentile(raw[:count], GREY_PERCENTILES)
    scale = 255.0 / max(float(hi - lo), 1e-6)
    rows, cols = raw.shape[1:]
    shrink = min(1.0, MAX_CLIP_WIDTH_PX / (2 * cols))
    size = (max(1, int(round(2 * cols * shrink))), max(1, int(round(rows * shrink))))
    frames = []
    for k in range(count):
        pair = np.hstack([raw[k], filtered[k]])
        grey = np.clip((pair - lo) * scale, 0, 255).astype(np.uint8)
        if shrink < 1.0:
            grey = cv2.resize(grey, size, interpolation=cv2.INTER_AREA)
        ok, png = cv2.imencode(".png", grey)
        if not ok:
            raise RuntimeError("OpenCV could not encode a clip frame as PNG")
        frames.append(png.tobytes())
    rate = min(float(fps) if fps and fps > 0 else 15.0, MAX_PLAYBACK_FPS)
    return ClipFrames(frames, 1000.0 / rate, size, gain)
