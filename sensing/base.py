"""The contract of every frame source (camera, video file, synthetic camera).

A source yields grey frames with timestamps on a monotonic time base in s.
Images are ``(rows, cols)`` arrays; ``float32`` grey levels 0..255 unless
a source says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

__all__ = ["Frame", "FrameSource"]


@dataclass(frozen=True)
class Frame:
    """One grey frame.

    Attributes
    ----------
    index : int
        Frame counter of the source, from 0; a gap means frames were dropped.
    t : float
        Capture time in s on the source's monotonic clock.
    image : ndarray, shape (rows, cols), float32
        Grey levels 0..255.
    """

    index: int
    t: float
    image: np.ndarray


@runtime_checkable
class FrameSource(Protocol):
    """Anything that delivers :class:`Frame` objects one at a time."""

    #: nominal frame rate in Hz (measured rates are reported separately)
    fps: float

    def open(self) -> None: ...

    def read(self) -> Frame: ...

    def close(self) -> None: ...
