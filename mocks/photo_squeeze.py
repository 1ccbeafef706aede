"""Squeeze videos made from real photographs warped by known analytic fields, with their exact truth.

This family shares no code with palpate's own renderer (``mocks/render.py``,
``mocks/world.py``, ``mocks/objects.py``) nor with ``palpate.perception``:
accuracy measured on it is measured on video that the estimator's authors
did not make with the estimator's own assumptions.  It uses numpy, OpenCV,
scikit-image's photographs and palpate's error classes only.

The scene (image coordinates x right, y down; points are (x, y)):

* a static background: one photograph, at grey mean :data:`BACKGROUND_MEAN`;
* a textured block (another photograph, mean :data:`BLOCK_MEAN`), a
  rectangle ``2L x 2W`` (L = 0.3 rows along a, W = 0.3 cols across a; about
  36 % of the frame) centred on p, its length along the squeeze axis
  ``a = (sin t, cos t)``, t = ``tilt_deg`` from vertical (t > 0 turns a
  counter-clockwise on screen); p is near the frame centre (a seeded offset
  of up to 4 % of each side, so that it is neither central nor on the pixel
  grid);
* two dark jaws (mean :data:`JAW_MEAN`, a faint texture) against the block's
  ends, a bit wider than the block, moving rigidly along a with the ends.

The motion: a displacement field u(X) of :mod:`palpate.mocks.squeeze_fields`
(px at full squeeze), scaled so that the block's end faces move at most
``deflection_px``; the squeeze level of frame t is the raised cosine
``s(t) = (1 - cos(2 pi t / T)) / 2`` (t = 0 .. n-1, T = ``period_frames``,
non-integer allowed; frame 0 is at rest, the jaws are closest at t = T/2),
or any given per-frame ``levels`` s(t) in 0..1 (a coded stimulus, a lagged
copy of a command), and frame t shows the material point X at ``x = X + s(t) u(X)``.  Frames are
rendered by the inverse map (X solved from x by fixed-point iteration) on a
2x supersampled grid from band-limited textures (cubic splines), then box-averaged
to the frame size, then passed through a :class:`CameraModel`.

The truth (exact, from the analytic field, never from the rendered frames):

* ``flow_truth`` ``(n-1, rows, cols, 2)`` px/frame (u = +x, v = +y): the
  displacement from frame t to t+1 of the material seen at pixel x of frame
  t, ``(s(t+1) - s(t)) u(X_t(x))`` on the block, the rigid jaw motion on the
  jaws, 0 on the background (a background pixel that the block covers in the
  next frame keeps flow 0: it is occluded, not moved);
* ``mask`` ``(rows, cols)`` bool: the block's pixels in frame 0, i.e. at rest
  (pixel centre inside the rectangle); ``object_mask_at(t)`` gives frame t's;
* ``center_xy`` p (px), ``axis_xy`` a (unit; its sign is a convention, +a
  points to the lower jaw at tilt 0);
* ``nu``: seed 000's eq. 7 on that exact flow, ``sum |V . F| / sum |V|`` with
  ``F = -sign(d . a) a``, ``d = x - p``, summed over the block's pixels of each
  frame t (``object_mask_at(t)``, the pixels showing block material) and over
  all n-1 frame pairs; ``nu_rest_mask`` is the same sum over the fixed rest
  mask instead (it includes jaw pixels where the jaws move into it; the two
  differ by the boundary only, a measure of how much the choice matters).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from dataclasses import field as _field
from functools import cached_property
from typing import Any, Protocol

import cv2
import numpy as np
from scipy import ndimage

from palpate.errors import UserError
from palpate.mocks.camera_model import CameraModel, apply_camera, blur
from palpate.mocks.photo_textures import make_texture
from palpate.mocks.squeeze_fields import FIELDS, NONUNIFORM_CONTRAST, SqueezeField, axis_from_tilt, make_field

__all__ = ["SqueezeClip", "make_squeeze_clip", "squeeze_level", "analytic_affine_nu", "FIELDS", "Distractor",
           "DistractorScene"]

#: block half-length along a, as a fraction of the frame's rows (and half-width across a, of its columns):
#: 0.6 rows x 0.6 cols, about 36 % of the frame, the size of the issue's example block
BLOCK_HALF_LENGTH_FRAC = 0.30
BLOCK_HALF_WIDTH_FRAC = 0.30
#: jaw thickness along a (fraction of rows) and how far each jaw overhangs the block's side (fraction of W)
JAW_THICKNESS_FRAC = 0.10
JAW_OVERHANG_FRAC = 0.15
#: grey means: a mid-grey block on a slightly darker table, dark jaws
BLOCK_MEAN = 128.0
BACKGROUND_MEAN = 112.0
JAW_MEAN = 40.0
#: the jaws' faint texture (grey-level std): real jaws are not perfectly flat, but carry little texture
JAW_TEXTURE_STD = 2.0
#: p is offset from the frame centre by up to this fraction of each side (seeded)
CENTER_JITTER_FRAC = 0.04
#: supersampling factor of the rendering (box-averaged to the frame size)
SUPERSAMPLE = 2
#: px of texture kept around the block so that bicubic sampling at its edge reads real texture
TEXTURE_MARGIN_PX = 4
#: the block must stay this many px inside the frame
FRAME_MARGIN_PX = 2.0
#: bounds of the parameters (the block must fit and the fixed-point inverse must contract)
MAX_TILT_DEG = 25.0
MAX_BULGE = 1.0
MAX_DEFLECTION_FRAC = 0.15  # of L: a strain of 15 % at most
MAX_TEXTURE_STD = 100.0
MIN_SIDE_PX = 48
#: the brightness change of the block's motion (the scale of a flicker distractor) is measured this many px
#: inside the block: its edge against the background is not the texture's gradient
MOTION_BRIGHTNESS_INSET_PX = 3
#: squeeze levels closer than this are the same rendered frame (exact repeats of an integer period)
LEVEL_DECIMALS = 12


def squeeze_level(n_frames: int, period_frames: float) -> np.ndarray:
    """The raised-cosine squeeze ``s(t) = (1 - cos(2 pi t / T)) / 2`` for t = 0..n-1, shape (n,), 0..1."""
    t = np.arange(n_frames, dtype=np.float64)
    return 0.5 * (1.0 - np.cos(2.0 * np.pi * t / float(period_frames)))


def analytic_affine_nu(half_length_px: float, half_width_px: float, bulge: float) -> float:
    """eq. 7 of the affine field over a continuous ``2L x 2W`` rectangle, in the small-squeeze limit.

    The flow is proportional to ``(-sigma, b rho)`` in the block's frame, so
    ``nu = int |sigma| / int sqrt(sigma^2 + b^2 rho^2)``, with the closed form
    ``int_0^A int_0^B sqrt(x^2 + y^2) = (2 A B D + A^3 ln((B + D) / A) + B^3 ln((A + D) / B)) / 6``,
    ``D = sqrt(A^2 + B^2)`` (x = sigma, y = b rho, A = L, B = b W).
    """
    length, width, b = float(half_length_px), float(half_width_px), float(bulge)
    if b == 0.0:
        return 1.0
    big_a, big_b = length, b * width
    d = math.hypot(big_a, big_b)
    integral = (2 * big_a * big_b * d + big_a ** 3 * math.log((big_b + d) / big_a)
                + big_b ** 3 * math.log((big_a + d) / big_b)) / 6.0
    return (0.5 * length ** 2 * width) / (integral / b)


@dataclass(frozen=True, eq=False)
class SqueezeClip:
    """A rendered squeeze clip and its exact truth (see the module docstring for every convention).

    Attributes
    ----------
    video : ndarray, shape (n, rows, cols), float32
        Grey levels after the camera (integers 0..255 when it quantizes).
    mask : ndarray, shape (rows, cols), bool
        The block's pixels in frame 0 (at rest, unless given ``levels`` start above 0).
    jaw_masks : ndarray, shape (2, rows, cols), bool
        The upper (-a side) and lower (+a side) jaw in frame 0.
    center_xy : ndarray, shape (2,)
        p = (x, y) px; it does not move.
    axis_xy : ndarray, shape (2,)
        a = (ax, ay), unit, x right, y down.
    nu : float
        eq. 7 on the exact flow over the block's pixels of each frame and all frame pairs (NaN when still).
    nu_rest_mask : float
        The same over the fixed rest ``mask``.
    period_frames : float
    squeeze : ndarray, shape (n,)
        s(t), 0..1: the raised cosine, or the ``levels`` given to :func:`make_squeeze_clip`.
    peak_deflection_px : float
        The largest |displacement| of the block's end faces at full squeeze (= ``deflection_px``).
    jaw_travel_px : float
        How far each jaw (and end face) moves along a at full squeeze.
    displacement_field : SqueezeField
    camera : CameraModel
    texture, background, field, deflection_px, texture_std, noise, tilt_deg, bulge, seed
        The parameters the clip was made with (``texture``/``background`` are names,
        or ``"array"`` for a given image).
    """

    video: np.ndarray = _field(repr=False)
    mask: np.ndarray = _field(repr=False)
    jaw_masks: np.ndarray = _field(repr=False)
    center_xy: np.ndarray
    axis_xy: np.ndarray
    nu: float
    nu_rest_mask: float
    period_frames: float
    squeeze: np.ndarray = _field(repr=False)
    peak_deflection_px: float
    jaw_travel_px: float
    displacement_field: SqueezeField
    camera: CameraModel
    texture: str
    background: str
    field: str
    deflection_px: float
    texture_std: float
    noise: float
    tilt_deg: float
    bulge: float
    seed: int
    level_fields: np.ndarray = _field(repr=False)  # (k, rows, cols, 2) float32: u(X_s(x)) per distinct level
    level_objects: np.ndarray = _field(repr=False)  # (k, rows, cols) bool: block pixels per distinct level
    frame_level: np.ndarray = _field(repr=False)  # (n,) int: which distinct level each frame shows

    @property
    def n_frames(self) -> int:
        return int(self.video.shape[0])

    @cached_property
    def flow_truth(self) -> np.ndarray:
        """Exact frame-to-frame flow, (n-1, rows, cols, 2) float32 px/frame, u = +x, v = +y, on frame t's grid."""
        step = np.diff(self.squeeze).astype(np.float32)
        return self.level_fields[self.frame_level[:-1]] * step[:, None, None, None]

    def object_mask_at(self, t: int) -> np.ndarray:
        """The block's pixels in frame t, shape (rows, cols) bool."""
        return self.level_objects[self.frame_level[t]]

    def parameters(self) -> dict[str, Any]:
        """The parameters as JSON-ready values."""
        return {"texture": self.texture, "background": self.background, "field": self.field,
                "deflection_px": self.deflection_px, "texture_std": self.texture_std, "noise": self.noise,
                "tilt_deg": self.tilt_deg, "bulge": self.bulge, "n_frames": self.n_frames,
                "period_frames": self.period_frames, "size": list(self.mask.shape), "seed": self.seed}


@dataclass(frozen=True)
class DistractorScene:
    """What a distractor needs to know of the scene to overlap the block (see :class:`Distractor`).

    Attributes
    ----------
    rows, cols : int
        Frame size, px.
    center_xy, axis_xy, normal_xy : ndarray, shape (2,)
        p (px), the squeeze axis a and the unit normal across it ``(a_y, -a_x)``.
    half_length_px, half_width_px : float
        L (along a) and W (across a) of the block at rest, px.
    peak_deflection_px : float
        The block's peak deflection (the scale of "the object's motion").
    motion_brightness : float
        The brightness change the object's motion makes at the texture's
        gradient: the mean over the block's inside (3 px from its edge) of
        ``|grad I . u|`` at full squeeze, linear grey levels (first order; 0 for
        a still block).
    block_mask : ndarray, shape (rows, cols), bool
        The block's pixels at rest.
    block_mean : float
        The block's mean grey level.
    """

    rows: int
    cols: int
    center_xy: np.ndarray
    axis_xy: np.ndarray
    normal_xy: np.ndarray
    half_length_px: float
    half_width_px: float
    peak_deflection_px: float
    motion_brightness: float
    block_mask: np.ndarray
    block_mean: float


class Distractor(Protocol):
    """Something in the scene that is not the object (a shadow, a cable, a flicker): :mod:`.distractors`.

    ``render(frames, scene)`` changes the linear scene frames ``(n, rows, cols)``
    float32 in place (before the camera's blur and noise); the clip's truth
    stays that of the block alone.
    """

    def render(self, frames: np.ndarray, scene: DistractorScene) -> None: ...


@dataclass(frozen=True)
class _Scene:
    """The scene's geometry and textures (internal)."""

    rows: int
    cols: int
    p: np.ndarray
    a: np.ndarray
    n: np.ndarray
    field: SqueezeField
    jaw_thickness: float
    jaw_half_width: float
    block_tex: np.ndarray  # cubic-spline coefficients of each texture (see _spline)
    background_tex: np.ndarray
    jaw_tex: np.ndarray

    def layers(self, x: np.ndarray, y: np.ndarray, s: float) -> dict[str, np.ndarray]:
        """What is at image points (x, y) px at squeeze level s: layer masks and material coordinates."""
        length, width = self.field.half_length_px, self.field.half_width_px
        dx, dy = x - self.p[0], y - self.p[1]
        sigma = dx * self.a[0] + dy * self.a[1]
        rho = dx * self.n[0] + dy * self.n[1]
        travel = s * self.field.end_travel_px
        across = np.abs(rho) <= self.jaw_half_width
        top_sigma = sigma - travel  # the upper jaw (at -a) moves by +travel along a
        bottom_sigma = sigma + travel
        jaw_top = across & (top_sigma >= -length - self.jaw_thickness) & (top_sigma <= -length)
        jaw_bottom = across & (bottom_sigma >= length) & (bottom_sigma <= length + self.jaw_thickness)
        # only points within the largest displacement of the block can show it: invert the field there
        reach = 1.0 + s * _reach(self.field)
        near = (np.abs(sigma) <= length + reach) & (np.abs(rho) <= width + reach)
        sigma0, rho0 = sigma.copy(), rho.copy()
        sigma0[near], rho0[near] = self.field.invert(sigma[near], rho[near], s)
        block = (np.abs(sigma0) <= length) & (np.abs(rho0) <= width) & ~jaw_top & ~jaw_bottom
        return {"sigma": sigma, "rho": rho, "sigma0": sigma0, "rho0": rho0, "block": block,
                "jaw_top": jaw_top, "jaw_bottom": jaw_bottom, "travel": np.float64(travel)}

    @cached_property
    def grid(self) -> tuple[np.ndarray, np.ndarray]:
        """Image coordinates (x, y) px of the supersampled grid, each ``(rows * SS, cols * SS)``."""
        ss = SUPERSAMPLE
        xs = (np.arange(self.cols * ss) + 0.5) / ss - 0.5
        ys = (np.arange(self.rows * ss) + 0.5) / ss - 0.5
        return np.meshgrid(xs, ys)

    @cached_property
    def backdrop(self) -> np.ndarray:
        """The static background on the supersampled grid (sampled once for every frame)."""
        return _sample(self.background_tex, *self.grid)

    def render(self, s: float) -> np.ndarray:
        """The scene at squeeze level s, ``(rows, cols)`` float32 linear grey levels (2x supersampled, box-averaged)."""
        x, y = self.grid
        lay = self.layers(x, y, s)
        image = self.backdrop.copy()
        t_rows, t_cols = self.block_tex.shape
        on = lay["block"]
        image[on] = _sample(self.block_tex, lay["rho0"][on] + (t_cols - 1) / 2.0,
                            lay["sigma0"][on] + (t_rows - 1) / 2.0)
        shift = float(lay["travel"])
        for name, sign in (("jaw_top", 1.0), ("jaw_bottom", -1.0)):
            on = lay[name]
            image[on] = _sample(self.jaw_tex, x[on] - sign * shift * self.a[0], y[on] - sign * shift * self.a[1])
        return cv2.resize(image.astype(np.float32), (self.cols, self.rows), interpolation=cv2.INTER_AREA)

    def truth(self, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """At squeeze level s on the pixel grid: ``u(X_s(x))`` (rows, cols, 2) px (x, y); block, upper, lower jaw masks."""
        y, x = np.mgrid[0:self.rows, 0:self.cols].astype(np.float64)
        lay = self.layers(x, y, s)
        us, ur = self.field.displacement(lay["sigma0"], lay["rho0"])
        block = lay["block"]
        disp = np.zeros((self.rows, self.cols, 2))
        for k in range(2):
            disp[..., k] = np.where(block, us * self.a[k] + ur * self.n[k], 0.0)
            disp[..., k] += np.where(lay["jaw_top"], self.field.end_travel_px * self.a[k], 0.0)
            disp[..., k] -= np.where(lay["jaw_bottom"], self.field.end_travel_px * self.a[k], 0.0)
        return disp.astype(np.float32), block, lay["jaw_top"], lay["jaw_bottom"]


def _reach(disp_field: SqueezeField) -> float:
    """An upper bound of |u| over the block at full squeeze, px (each field's axial and transverse parts bounded)."""
    axial = disp_field.eps * disp_field.half_length_px * (1.0 + NONUNIFORM_CONTRAST / math.pi)
    transverse = 1.5 * (1.0 + NONUNIFORM_CONTRAST) * disp_field.bulge * disp_field.eps * disp_field.half_width_px
    return float(np.hypot(axial, transverse))


def _sample(coefficients: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    """Cubic-spline samples at (map_x, map_y) texture px of a texture given by its spline ``coefficients``.

    scipy's ``map_coordinates`` is used rather than ``cv2.remap``: OpenCV
    rounds sample positions to 1/32 px, a staircase as large as a whole
    frame-to-frame motion at 0.2 px deflection.
    """
    return ndimage.map_coordinates(coefficients, [map_y, map_x], order=3, prefilter=False, mode="mirror",
                                   output=np.float64)


def _spline(texture: np.ndarray) -> np.ndarray:
    """Cubic B-spline coefficients of a texture (for :func:`_sample`), float64."""
    return ndimage.spline_filter(np.asarray(texture, np.float64), order=3, mode="mirror")


def _check_number(name: str, value: float, low: float, high: float) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise UserError(f"squeeze clip: {name}={value!r} is not a number") from None
    if not (math.isfinite(v) and low <= v <= high):
        raise UserError(f"squeeze clip: {name}={value!r} is out of range (need {low:g} .. {high:g})")
    return v


def _source_name(source: str | np.ndarray) -> str:
    return source if isinstance(source, str) else "array"


def make_squeeze_clip(*, texture: str | np.ndarray = "brick", background: str | np.ndarray = "grass",
                      field: str = "affine", deflection_px: float = 3.0, texture_std: float = 20.0,
                      noise: float = 1.0, tilt_deg: float = 0.0, bulge: float = 0.3, n_frames: int = 243,
                      period_frames: float = 16.0, size: tuple[int, int] = (240, 320),
                      camera: CameraModel | None = None, seed: int = 0,
                      background_std: float | None = None, levels: np.ndarray | None = None,
                      distractors: tuple[Distractor, ...] = ()) -> SqueezeClip:
    """Render a squeeze clip of a photographed block and compute its exact truth.

    Parameters
    ----------
    texture, background : str or ndarray
        The block's and the background's photograph: a name of
        :data:`palpate.mocks.photo_textures.TEXTURES` or a grey image array.
    field : {"affine", "nonuniform", "barrel"}
        The displacement field (:mod:`palpate.mocks.squeeze_fields`).
    deflection_px : float
        Peak deflection: the largest |displacement| of the block's end faces at
        full squeeze, px (0 gives a still scene, ``nu`` NaN).
    texture_std : float
        The block texture's grey-level std (its contrast), about :data:`BLOCK_MEAN`.
    noise : float
        Read-noise std in grey levels; it overrides ``camera.read_noise_std``.
    tilt_deg : float
        Tilt of the squeeze axis from vertical, degrees (a = (sin t, cos t)).
    bulge : float
        Transverse expansion over axial compression (0 .. 1).
    n_frames : int
    period_frames : float
        T in frames (>= 2, non-integer allowed).
    size : (rows, cols)
    camera : CameraModel, optional
        Default ``CameraModel()`` (0.8 px blur, linear, no shot noise, 8 bits);
        :meth:`CameraModel.ideal` for the scene as rendered.
    seed : int
        Seeds where the textures are cut, p's offset and the noise.
    background_std : float, optional
        The background's grey-level std (default: ``texture_std``).
    levels : ndarray, shape (n_frames,), optional
        The squeeze level of each frame (the fraction of the peak deflection,
        0..1), replacing the raised cosine ``squeeze_level(n_frames,
        period_frames)``; e.g. a lagged copy of a command's shape gives a
        video with a known phase lag.  The truth (flow, nu, mask) follows
        these levels; ``period_frames`` is then only recorded.
    distractors : tuple of Distractor
        Things overlapping the block that are not the object (shadows,
        cables, light flicker: :mod:`palpate.mocks.distractors`), drawn on the
        linear scene of every frame before the camera; the truth (flow, nu,
        mask) stays the block's.

    Returns
    -------
    SqueezeClip

    Raises
    ------
    UserError
        A parameter out of range (one line naming it), an unknown texture or
        field, a missing scikit-image or data file.
    """
    if field not in FIELDS:
        raise UserError(f"squeeze clip: field={field!r} is unknown (need one of {', '.join(FIELDS)})")
    try:
        rows, cols = (int(v) for v in size)
    except (TypeError, ValueError):
        raise UserError(f"squeeze clip: size={size!r} must be (rows, cols)") from None
    if min(rows, cols) < MIN_SIDE_PX:
        raise UserError(f"squeeze clip: size={size!r} is too small (need at least {MIN_SIDE_PX} px a side)")
    if not isinstance(n_frames, (int, np.integer)) or n_frames < 2:
        raise UserError(f"squeeze clip: n_frames={n_frames!r} must be an integer >= 2")
    period = _check_number("period_frames", period_frames, 2.0, 1e9)
    length, width = BLOCK_HALF_LENGTH_FRAC * rows, BLOCK_HALF_WIDTH_FRAC * cols
    deflection = _check_number("deflection_px", deflection_px, 0.0, MAX_DEFLECTION_FRAC * length)
    contrast = _check_number("texture_std", texture_std, 1e-3, MAX_TEXTURE_STD)
    bg_contrast = contrast if background_std is None else _check_number("background_std", background_std, 0.0,
                                                                           MAX_TEXTURE_STD)
    read_noise = _check_number("noise", noise, 0.0, 255.0)
    tilt = _check_number("tilt_deg", tilt_deg, -MAX_TILT_DEG, MAX_TILT_DEG)
    b = _check_number("bulge", bulge, 0.0, MAX_BULGE)
    cam = CameraModel() if camera is None else camera
    if not isinstance(cam, CameraModel):
        raise UserError(f"squeeze clip: camera must be a CameraModel, got {type(camera).__name__}")
    cam = replace(cam, read_noise_std=read_noise)
    rng = np.random.default_rng(seed)

    a = axis_from_tilt(tilt)
    n_vec = np.array([a[1], -a[0]])
    jitter = rng.uniform(-CENTER_JITTER_FRAC, CENTER_JITTER_FRAC, size=2) * np.array([cols, rows])
    p = np.array([(cols - 1) / 2.0, (rows - 1) / 2.0]) + jitter
    disp_field = (make_field(field, length, width, deflection, b) if deflection > 0
                  else SqueezeField(field, length, width, 0.0, b))
    _check_fits(p, a, n_vec, disp_field, rows, cols)

    t_shape = (math.ceil(2 * length) + 2 * TEXTURE_MARGIN_PX, math.ceil(2 * width) + 2 * TEXTURE_MARGIN_PX)
    block_tex = make_texture(texture, t_shape, contrast, BLOCK_MEAN, rng)
    background_tex = make_texture(background, (rows, cols), bg_contrast, BACKGROUND_MEAN, rng) if bg_contrast > 0 \
        else np.full((rows, cols), BACKGROUND_MEAN, np.float32)
    jaw_tex = make_texture(background, (rows, cols), JAW_TEXTURE_STD, JAW_MEAN, rng)
    scene = _Scene(rows, cols, p, a, n_vec, disp_field, JAW_THICKNESS_FRAC * rows,
                   width * (1.0 + JAW_OVERHANG_FRAC), _spline(block_tex), _spline(background_tex), _spline(jaw_tex))

    s = squeeze_level(n_frames, period) if levels is None else _check_levels(levels, n_frames)
    levels, frame_level = np.unique(np.round(s, LEVEL_DECIMALS), return_inverse=True)
    frame_level = frame_level.reshape(-1).astype(np.intp)
    clean = np.stack([scene.render(float(level)) for level in levels])
    extras = tuple(distractors)
    for extra in extras:
        if not callable(getattr(extra, "render", None)):
            raise UserError(f"squeeze clip: distractors must have a render(frames, scene) method, got "
                            f"{type(extra).__name__}")
    if extras:  # they change every frame: render them on each frame's scene, then blur every frame
        frames = clean[frame_level]
        context = _distractor_scene(scene, clean[frame_level[0]], float(levels[frame_level[0]]), deflection)
        for extra in extras:
            extra.render(frames, context)
        video = apply_camera(frames, cam, rng)
    else:
        clean = blur(clean, cam.psf_sigma_px)
        video = apply_camera(clean[frame_level], cam, rng, blurred=True)

    fields, objects, jaws0 = [], [], None
    for index, level in enumerate(levels):
        disp, block, jaw_top, jaw_bottom = scene.truth(float(level))
        fields.append(disp)
        objects.append(block)
        if index == frame_level[0]:  # frame 0's level (the rest, s = 0, for the raised cosine)
            jaws0 = np.stack([jaw_top, jaw_bottom])
    level_fields, level_objects = np.stack(fields), np.stack(objects)
    rest = level_objects[frame_level[0]]
    nu, nu_rest = _truth_nu(level_fields, level_objects, rest, frame_level, s, p, a)
    return SqueezeClip(
        video=video, mask=rest, jaw_masks=jaws0, center_xy=p, axis_xy=a, nu=nu, nu_rest_mask=nu_rest,
        period_frames=period, squeeze=s, peak_deflection_px=deflection, jaw_travel_px=disp_field.end_travel_px,
        displacement_field=disp_field, camera=cam, texture=_source_name(texture),
        background=_source_name(background), field=field, deflection_px=deflection, texture_std=contrast,
        noise=read_noise, tilt_deg=tilt, bulge=b, seed=int(seed), level_fields=level_fields,
        level_objects=level_objects, frame_level=frame_level)


def _distractor_scene(scene: _Scene, first: np.ndarray, first_level: float, deflection: float) -> DistractorScene:
    """The scene as distractors see it; the motion's brightness change measured on frame 0's image."""
    disp, block, _, _ = scene.truth(first_level)
    gy, gx = np.gradient(first.astype(np.float64))
    inset = ndimage.binary_erosion(block, iterations=MOTION_BRIGHTNESS_INSET_PX)
    change = np.abs(gx * disp[..., 0] + gy * disp[..., 1])[inset if inset.any() else block]
    rest = scene.truth(0.0)[1] if first_level != 0.0 else block
    return DistractorScene(scene.rows, scene.cols, scene.p.copy(), scene.a.copy(), scene.n.copy(),
                           scene.field.half_length_px, scene.field.half_width_px, float(deflection),
                           float(change.mean()) if change.size else 0.0, rest, BLOCK_MEAN)


def _check_levels(levels: np.ndarray, n_frames: int) -> np.ndarray:
    """The given per-frame squeeze levels as float64 (n_frames,), each finite and in 0..1."""
    try:
        s = np.asarray(levels, dtype=np.float64)
    except (TypeError, ValueError):
        raise UserError("squeeze clip: levels must be an array of numbers (one per frame, 0..1)") from None
    if s.shape != (n_frames,):
        raise UserError(f"squeeze clip: levels has shape {s.shape}, need ({n_frames},) (one level per frame)")
    if not np.all(np.isfinite(s)) or s.min() < 0.0 or s.max() > 1.0:
        raise UserError(f"squeeze clip: levels must be finite and within 0 .. 1 (got {np.nanmin(s):g} .. "
                        f"{np.nanmax(s):g})")
    return s.copy()


def _check_fits(p: np.ndarray, a: np.ndarray, n_vec: np.ndarray, disp_field: SqueezeField, rows: int,
                cols: int) -> None:
    """The block, bulged at full squeeze, must stay inside the frame (the jaws may be cut by its edge)."""
    length, width = disp_field.half_length_px, disp_field.half_width_px
    sig, rh = np.meshgrid(np.linspace(-length, length, 41), np.array([-width, width]))
    sig = np.concatenate([sig.ravel(), np.array([-length, length]).repeat(41)])
    rh = np.concatenate([rh.ravel(), np.tile(np.linspace(-width, width, 41), 2)])
    us, ur = disp_field.displacement(sig, rh)
    for level in (0.0, 1.0):
        x = p[0] + (sig + level * us) * a[0] + (rh + level * ur) * n_vec[0]
        y = p[1] + (sig + level * us) * a[1] + (rh + level * ur) * n_vec[1]
        if (x.min() < FRAME_MARGIN_PX or y.min() < FRAME_MARGIN_PX or x.max() > cols - 1 - FRAME_MARGIN_PX
                or y.max() > rows - 1 - FRAME_MARGIN_PX):
            raise UserError(f"squeeze clip: the block does not fit in a {cols}x{rows} frame at this tilt and "
                            "deflection (reduce tilt_deg or enlarge size)")


def _truth_nu(level_fields: np.ndarray, level_objects: np.ndarray, rest: np.ndarray, frame_level: np.ndarray,
              s: np.ndarray, p: np.ndarray, a: np.ndarray) -> tuple[float, float]:
    """eq. 7 on the exact flow: over each frame's block pixels, and over the rest mask."""
    rows, cols = rest.shape
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float64)
    along = np.sign((x - p[0]) * a[0] + (y - p[1]) * a[1])
    par = np.abs(along * (level_fields[..., 0] * a[0] + level_fields[..., 1] * a[1]))  # |V . F| per unit step
    mag = np.hypot(level_fields[..., 0], level_fields[..., 1])
    weight = np.abs(np.diff(s))  # |s(t+1) - s(t)|, flow of pair t = weight * field of frame t's level
    per_level = np.bincount(frame_level[:-1], weights=weight, minlength=level_fields.shape[0])

    def ratio(masks: np.ndarray) -> float:
        num = float(np.sum(per_level * np.sum(par * masks, axis=(1, 2), dtype=np.float64)))
        den = float(np.sum(per_level * np.sum(mag * masks, axis=(1, 2), dtype=np.float64)))
        return num / den if den > 0 else float("nan")

    return ratio(level_objects), ratio(np.broadcast_to(rest, level_objects.shape))
