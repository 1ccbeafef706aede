"""Interference that overlaps the squeezed block in :mod:`palpate.mocks.photo_squeeze` clips.

Three things a real scene does to the object's pixels that are not the
object's motion, each periodic at its own frequency (cycles per frame):

* :class:`ShadowBand`: a soft-edged shadow band (an arm, a moving tool)
  translating across the block: every pixel under it is darkened by a
  factor ``1 - depth b(q)``, ``b`` a box of ``width`` px with Gaussian edges
  of ``softness_px``, ``q`` the distance from the band's moving centre line;
* :class:`Cable`: a thin dark cable hanging from a pivot far above the
  frame, swinging across the block like a pendulum: it occludes what is
  behind it (an anti-aliased line of ``thickness_px`` at grey
  :data:`CABLE_GREY`);
* :class:`Flicker`: a light flickering on the block's region (or on the whole
  frame): a multiplicative brightness modulation ``1 + m cos(2 pi f t + phase)``.

Strength is relative to the object's own motion, so "3x the object's motion"
means the same thing on every clip: the shadow's and the cable's
displacement amplitude (at the block's centre) is ``motion`` times the block's
peak deflection; the flicker's brightness amplitude on the block
(``m x`` the block's mean grey) is ``motion`` times the brightness change the
block's motion makes at its texture's gradient
(:attr:`~palpate.mocks.photo_squeeze.DistractorScene.motion_brightness`, the
mean ``|grad I . u|`` at full squeeze inside the block).  An absolute ``amplitude_px`` /
``depth`` overrides that (e.g. for a still block).

The distractors are drawn on the linear scene, before the camera's blur and
noise; the clip's truth (flow, nu, mask) stays the block's alone.  Time is
the frame index t = 0 .. n-1.  Points ``(x, y)`` px, x right, y down.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import erf

from palpate.errors import UserError
from palpate.mocks.photo_squeeze import DistractorScene

__all__ = ["ShadowBand", "Cable", "Flicker", "CABLE_GREY", "INTERFERENCE_KINDS", "make_distractor"]

#: the cable's grey level: a dark rubber-coated cable under the scene's light
CABLE_GREY = 25.0
#: the cable's pivot lies this many frame heights above the block's centre: over the block the swing is then
#: almost a translation (the angle changes by under 2 degrees for a 6 px swing at 96 rows)
PIVOT_DISTANCE_ROWS = 2.0
#: the flicker's region edge is softened by this Gaussian (px): a light's spot has no sharp edge
FLICKER_EDGE_PX = 2.0
#: the names of :func:`make_distractor`
INTERFERENCE_KINDS = ("shadow", "cable", "flicker")


def _check(kind: str, name: str, value: float, low: float, high: float, *, open_low: bool = False) -> float:
    v = float(value)
    ok = math.isfinite(v) and (low < v if open_low else low <= v) and v <= high
    if not ok:
        raise UserError(f"{kind}: {name}={value!r} is out of range (need {'>' if open_low else ''}{low:g} .. {high:g})")
    return v


def _oscillation(n_frames: int, frequency_cpf: float, phase_rad: float) -> np.ndarray:
    t = np.arange(n_frames, dtype=np.float64)
    return np.sin(2.0 * np.pi * frequency_cpf * t + phase_rad)


def _amplitude(motion: float, amplitude_px: float | None, scene: DistractorScene) -> float:
    return float(amplitude_px) if amplitude_px is not None else motion * scene.peak_deflection_px


def _grid(scene: DistractorScene) -> tuple[np.ndarray, np.ndarray]:
    y, x = np.mgrid[0:scene.rows, 0:scene.cols].astype(np.float64)
    return x, y


def _direction(scene: DistractorScene, angle_deg: float) -> np.ndarray:
    """The unit vector at ``angle_deg`` from a toward the normal n."""
    t = math.radians(angle_deg)
    return math.cos(t) * scene.axis_xy + math.sin(t) * scene.normal_xy


@dataclass(frozen=True)
class ShadowBand:
    """A soft-edged shadow band translating across the block.

    Attributes
    ----------
    frequency_cpf : float
        Cycles per frame (0 < f < 0.5).
    motion : float
        Displacement amplitude over the block's peak deflection (3 = "3x the object's motion").
    amplitude_px : float, optional
        Absolute displacement amplitude, px (overrides ``motion``).
    angle_deg : float
        Direction of the band's motion from a toward n (90: across the squeeze axis; the band's lines then
        run along a).
    width_frac : float
        The band's width (between its half-dark edges) over the block's width across that direction.
    softness_px : float
        Gaussian std of its edges, px.
    depth : float
        Darkening in the band's middle (0..1: 0.5 halves the light).
    offset_frac : float
        The band's rest centre from p along its motion, in block half-widths (0: through p).
    phase_rad : float
    """

    frequency_cpf: float
    motion: float = 3.0
    amplitude_px: float | None = None
    angle_deg: float = 90.0
    width_frac: float = 0.35
    softness_px: float = 3.0
    depth: float = 0.5
    offset_frac: float = 0.0
    phase_rad: float = 0.0

    def __post_init__(self) -> None:
        _check("shadow band", "frequency_cpf", self.frequency_cpf, 0.0, 0.5, open_low=True)
        _check("shadow band", "motion", self.motion, 0.0, 100.0)
        if self.amplitude_px is not None:
            _check("shadow band", "amplitude_px", self.amplitude_px, 0.0, 1e4)
        _check("shadow band", "width_frac", self.width_frac, 0.0, 10.0, open_low=True)
        _check("shadow band", "softness_px", self.softness_px, 0.0, 100.0, open_low=True)
        _check("shadow band", "depth", self.depth, 0.0, 1.0)
        _check("shadow band", "offset_frac", self.offset_frac, -10.0, 10.0)

    def render(self, frames: np.ndarray, scene: DistractorScene) -> None:
        """Darken ``frames`` (n, rows, cols) float32 in place (see the class)."""
        d = _direction(scene, self.angle_deg)
        across = abs(d @ scene.axis_xy) * scene.half_length_px + abs(d @ scene.normal_xy) * scene.half_width_px
        half = 0.5 * self.width_frac * 2.0 * across
        x, y = _grid(scene)
        q0 = (x - scene.center_xy[0]) * d[0] + (y - scene.center_xy[1]) * d[1] - self.offset_frac * across
        shift = _amplitude(self.motion, self.amplitude_px, scene) * _oscillation(frames.shape[0], self.frequency_cpf,
                                                                                 self.phase_rad)
        scale = math.sqrt(2.0) * self.softness_px
        for frame, c in zip(frames, shift):
            q = q0 - c
            band = 0.5 * (erf((q + half) / scale) - erf((q - half) / scale))
            frame *= (1.0 - self.depth * band).astype(np.float32)


@dataclass(frozen=True)
class Cable:
    """A thin dark cable swinging across the block (a pendulum from a pivot far above it).

    Attributes
    ----------
    frequency_cpf : float
        Cycles per frame (0 < f < 0.5).
    motion : float
        Swing amplitude at the block's centre over the block's peak deflection.
    amplitude_px : float, optional
        Absolute swing amplitude at the block's centre, px (overrides ``motion``).
    angle_deg : float
        The hanging cable's direction from a toward n (0: along the squeeze axis; it then swings across it).
    thickness_px : float
        Its width, px.
    offset_frac : float
        Where it hangs at rest: from p across its length, in block half-widths.
    phase_rad : float
    """

    frequency_cpf: float
    motion: float = 3.0
    amplitude_px: float | None = None
    angle_deg: float = 15.0
    thickness_px: float = 2.5
    offset_frac: float = 0.2
    phase_rad: float = 0.0

    def __post_init__(self) -> None:
        _check("cable", "frequency_cpf", self.frequency_cpf, 0.0, 0.5, open_low=True)
        _check("cable", "motion", self.motion, 0.0, 100.0)
        if self.amplitude_px is not None:
            _check("cable", "amplitude_px", self.amplitude_px, 0.0, 1e4)
        _check("cable", "thickness_px", self.thickness_px, 0.0, 100.0, open_low=True)
        _check("cable", "offset_frac", self.offset_frac, -10.0, 10.0)

    def render(self, frames: np.ndarray, scene: DistractorScene) -> None:
        """Occlude ``frames`` (n, rows, cols) float32 in place by the cable."""
        hang = _direction(scene, self.angle_deg)
        side = np.array([hang[1], -hang[0]])
        reach = PIVOT_DISTANCE_ROWS * scene.rows
        rest = scene.center_xy + self.offset_frac * scene.half_width_px * side
        pivot = rest - reach * hang
        swing = _amplitude(self.motion, self.amplitude_px, scene) / reach  # rad
        theta = swing * _oscillation(frames.shape[0], self.frequency_cpf, self.phase_rad)
        x, y = _grid(scene)
        dx, dy = x - pivot[0], y - pivot[1]
        for frame, th in zip(frames, theta):
            c, s = math.cos(th), math.sin(th)
            normal = c * side + s * hang  # the cable's side direction turned by the swing
            q = dx * normal[0] + dy * normal[1]
            cover = np.clip(0.5 * self.thickness_px + 0.5 - np.abs(q), 0.0, 1.0).astype(np.float32)
            frame *= 1.0 - cover
            frame += cover * np.float32(CABLE_GREY)


@dataclass(frozen=True)
class Flicker:
    """A light flickering on the block's region (``region="object"``) or on the whole frame.

    Attributes
    ----------
    frequency_cpf : float
        Cycles per frame (0 < f < 0.5).
    motion : float
        Brightness amplitude on the block over the brightness change of its motion at its texture's gradient.
    depth : float, optional
        Absolute relative modulation m (0..1, overrides ``motion``).
    region : {"object", "frame"}
    phase_rad : float
    """

    frequency_cpf: float
    motion: float = 3.0
    depth: float | None = None
    region: str = "object"
    phase_rad: float = 0.0

    def __post_init__(self) -> None:
        _check("flicker", "frequency_cpf", self.frequency_cpf, 0.0, 0.5, open_low=True)
        _check("flicker", "motion", self.motion, 0.0, 100.0)
        if self.depth is not None:
            _check("flicker", "depth", self.depth, 0.0, 1.0)
        if self.region not in ("object", "frame"):
            raise UserError(f"flicker: region={self.region!r} is unknown (need 'object' or 'frame')")

    def modulation(self, scene: DistractorScene) -> float:
        """The relative modulation m of the light."""
        if self.depth is not None:
            return float(self.depth)
        return min(1.0, self.motion * scene.motion_brightness / scene.block_mean)

    def render(self, frames: np.ndarray, scene: DistractorScene) -> None:
        """Modulate ``frames`` (n, rows, cols) float32 in place."""
        gain = self.modulation(scene) * np.cos(2.0 * np.pi * self.frequency_cpf * np.arange(frames.shape[0])
                                               + self.phase_rad)
        if self.region == "frame":
            frames *= (1.0 + gain).astype(np.float32)[:, None, None]
            return
        spot = cv2.GaussianBlur(scene.block_mask.astype(np.float32), (0, 0), FLICKER_EDGE_PX)
        for frame, g in zip(frames, gain):
            frame *= 1.0 + np.float32(g) * spot


def make_distractor(kind: str, frequency_cpf: float, motion: float = 3.0, **kwargs: float | str) -> \
        ShadowBand | Cable | Flicker:
    """A distractor by name (``shadow``, ``cable``, ``flicker``) at ``frequency_cpf`` and relative ``motion``."""
    classes = {"shadow": ShadowBand, "cable": Cable, "flicker": Flicker}
    if kind not in classes:
        raise UserError(f"distractor: kind={kind!r} is unknown (need one of {', '.join(INTERFERENCE_KINDS)})")
    return classes[kind](frequency_cpf=frequency_cpf, motion=motion, **kwargs)
