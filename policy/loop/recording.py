"""Reading a recorded window of a run folder back: frames, time stamps, actuator trace.

This is the one reader of the array data a probe writes (``window_NNN``,
``reference``, ``approach``, ``grip_check``); the report, ``replay`` and
``analyze RUN`` go through it, so the storage format can change in one
place.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from palpate.actuators.trace import Trace
from palpate.errors import UserError

__all__ = ["WindowRecording", "read_window"]


@dataclass
class WindowRecording:
    """One recorded phase of a probe.

    Attributes
    ----------
    frames : ndarray, shape (n, rows, cols) float32 or (n, rows, cols, 3) uint8
        Camera frames (grey float32 in 0..255, or colour BGR as recorded);
        ``(0, 0, 0)`` for a phase without video (approach, grip check).
    frame_t : ndarray, shape (n,)
        Frame time stamps on the rig clock, s.
    frame_index : ndarray, shape (n,) int64
        The camera's frame counter.
    trace : Trace
        What was commanded and measured, one row per setpoint.
    peak_effort : ndarray, shape (cycles,)
        Peak effort of each squeeze cycle, in the device's unit.
    meta : dict
        Anything else the writer stored about the phase.
    """

    frames: np.ndarray
    frame_t: np.ndarray
    frame_index: np.ndarray
    trace: Trace
    peak_effort: np.ndarray = field(default_factory=lambda: np.zeros(0))
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def grey_frames(self) -> np.ndarray:
        """Frames as grey float32, shape (n, rows, cols)."""
        frames = self.frames
        if frames.ndim == 4:
            weights = np.array([0.114, 0.587, 0.299], np.float32)  # BGR luma
            return (frames.astype(np.float32) @ weights).astype(np.float32)
        return frames.astype(np.float32, copy=False)


def read_window(run_dir: str | Path, file_name: str) -> WindowRecording:
    """The phase a run record names (``records.jsonl``'s ``file`` field).

    Parameters
    ----------
    run_dir : str or Path
        The run folder.
    file_name : str
        The file name recorded for the phase, e.g. ``window_000.npz``.

    Raises
    ------
    UserError
        When the file is missing or not a recording.
    """
    path = Path(run_dir) / file_name
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise UserError(f"{path}: cannot read the recording ({exc})") from None
    empty = np.zeros(0)
    return WindowRecording(
        frames=arrays.get("frames", np.zeros((0, 0, 0), np.float32)),
        frame_t=arrays.get("frame_t", empty),
        frame_index=arrays.get("frame_index", np.zeros(0, np.int64)),
        trace=Trace.from_arrays(arrays, "trace"),
        peak_effort=arrays.get("peak_effort", empty),
    )
