"""A simulated clock: time advances only when someone sleeps on it.

``SimulatedClock`` satisfies :class:`palpate.actuators.base.Clock`.  Every
advance calls the callbacks registered with :meth:`SimulatedClock.on_advance`
(the mock gripper and through it the world), so the simulation follows the
clock deterministically and as fast as the machine runs.
"""

from __future__ import annotations

import math
from collections.abc import Callable

__all__ = ["SimulatedClock"]


class SimulatedClock:
    """Deterministic time in s, advanced by :meth:`sleep` or :meth:`advance_to`.

    Parameters
    ----------
    start : float
        Initial time, s.
    """

    def __init__(self, start: float = 0.0) -> None:
        if not math.isfinite(start):
            raise ValueError(f"clock start must be finite, got {start}")
        self._t = float(start)
        self._callbacks: list[Callable[[float], None]] = []

    def now(self) -> float:
        """Current simulated time, s."""
        return self._t

    def sleep(self, seconds: float) -> None:
        """Advance the time by ``seconds`` at once (non-positive: no-op)."""
        if not math.isfinite(seconds):
            raise ValueError(f"sleep needs a finite duration, got {seconds}")
        if seconds > 0:
            self.advance_to(self._t + seconds)

    def advance_to(self, t: float) -> None:
        """Set the time to ``t`` (not earlier than now) and notify the callbacks."""
        if not math.isfinite(t) or t < self._t:
            raise ValueError(f"clock cannot go from {self._t} s to {t} s")
        self._t = float(t)
        for callback in list(self._callbacks):
            callback(self._t)

    def on_advance(self, callback: Callable[[float], None]) -> Callable[[], None]:
        """Call ``callback(t)`` after every advance; returns a function that unregisters it."""
        self._callbacks.append(callback)

        def unregister() -> None:
            if callback in self._callbacks:
                self._callbacks.remove(callback)

        return unregister
