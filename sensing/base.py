"""The contract of every frame source (camera, video file, synthetic camera).

A source yields grey frames with timestamps on a monotonic time base in s.
Images are ``(rows, cols)`` arrays; ``float32`` grey levels 0..255 unless
a source says otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

__all__ = ["Frame", "FrameSource", "SettingStatus", "SettingReadback", "CameraReport", "ReportsSettings"]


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


#: what became of one camera setting: ``locked`` (asked, and the camera reports that value),
#: ``refused`` (the camera said no and reports another value), ``differs`` (it said yes but
#: reports another value, or none), ``free`` (not asked: the camera's own, e.g. automatic)
SettingStatus = Literal["locked", "refused", "differs", "free"]


@dataclass(frozen=True)
class SettingReadback:
    """One camera setting: what was asked and what the camera reports, read back after asking.

    Attributes
    ----------
    name : str
        ``fourcc``, ``width``, ``height``, ``fps``, ``auto_exposure``,
        ``exposure``, ``gain``, ``autofocus``, ``focus``, ``auto_white_balance``,
        ``white_balance_k``, ... (the source's own names).
    requested : float or str or None
        The value asked for (None: not asked).
    reported : float or str or None
        The value the camera reports now, in its own unit (None: it does not say).
    status : {"locked", "refused", "differs", "free"}
        See :data:`SettingStatus`.
    """

    name: str
    requested: float | str | None
    reported: float | str | None
    status: SettingStatus


@dataclass(frozen=True)
class CameraReport:
    """What a frame source says about itself and its settings (printed by a preview, kept in run records).

    Attributes
    ----------
    source : str
        The registered camera driver (``opencv``, ``synthetic``).
    device : str
        The device as given (index, path, URL, ``virtual``).
    backend : str
        The library backend that opened it (``V4L2``, ``FFMPEG``, ...; ``renderer`` for a simulation).
    settings : tuple of SettingReadback
        Every setting the source knows, asked for or not.
    extra : dict of str to object
        Anything else worth recording (a simulated lamp's flicker, the object filmed).
    """

    source: str
    device: str
    backend: str
    settings: tuple[SettingReadback, ...] = ()
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def refused(self) -> tuple[str, ...]:
        """Names of the settings asked for that the camera did not take (refused, or reports another value)."""
        return tuple(s.name for s in self.settings if s.status in ("refused", "differs"))

    def setting(self, name: str) -> SettingReadback:
        """The setting called ``name``.

        Raises
        ------
        KeyError
            When the source has no such setting (the message lists those it has).
        """
        for s in self.settings:
            if s.name == name:
                return s
        raise KeyError(f"{self.source} camera has no setting {name!r} (has: {', '.join(s.name for s in self.settings)})")

    def to_plain(self) -> dict[str, Any]:
        """The form kept in run records: settings by name, and the refused ones listed."""
        return {
            "source": self.source,
            "device": self.device,
            "backend": self.backend,
            "settings": {s.name: {"requested": s.requested, "reported": s.reported, "status": s.status}
                         for s in self.settings},
            "refused": list(self.refused),
            **({"extra": dict(self.extra)} if self.extra else {}),
        }


@runtime_checkable
class ReportsSettings(Protocol):
    """A frame source that can say what it asked of its camera and what the camera reports back."""

    def camera_report(self) -> CameraReport: ...
