"""Which pixels are the squeezed object: phase-locked motion above the noise floor, minus what moves rigidly.

From the lock-in displacement (:mod:`palpate.perception.lockin`):

1. *Phase-locked*: a pixel's periodic displacement power over what noise
   alone puts at the same number of frequencies, smoothed over
   ``smooth_px``, at least ``min_snr``.  Pure noise gives about 1, and a
   smoothed ratio of 8 over a connected patch does not happen by chance.
   The power must also be a fair share of the largest power nearby, so the
   blur of a strongly moving edge does not widen the object.
2. *Not rigid*: the jaws (and anything carried along with them) move with
   the stimulus too, but without strain.  The in-phase displacement field's
   local Jacobian (a weighted local affine fit over ``strain_px``, from the
   phase-locked pixels only, so a uniform jaw is judged by its edges) is
   compared with the median strain of the phase-locked pixels; a pixel
   whose strain is below ``rigid_share`` of it is rigid and left out.
3. *The object*: the connected parts holding at least ``keep_fraction`` of
   the largest part's power, or at least :data:`MIN_PART_PX` pixels, joined
   by their convex hull: the centre p of a squeeze hardly moves (and a stiff
   rim hardly strains), yet it is part of the object; the hull takes it in.
4. *Between the jaws*: where the object's texture is too flat or faint for
   its own motion to outline it, only the jaws' edges are phase-locked; two
   rigid parts moving against each other bound the object, and when the
   hull covers less than :data:`MIN_JAW_REGION_COVER` of the region between
   them, that region is the object (:func:`between_the_jaws`).

Arrays ``(rows, cols)``; lengths in px.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from scipy import ndimage

from palpate.perception.errors import InputError
from palpate.perception.geometry import global_phase, significant_hull, squeeze_geometry
from palpate.perception.lockin import LockinDisplacement

__all__ = ["ObjectMask", "object_mask", "mean_position_mask", "beyond_the_jaws", "between_the_jaws",
           "fitted_pixels"]

#: the axial profile of :func:`_past_the_ends`: 2 px bins, each needing this many locked pixels, and the
#: object's end where the profile first reaches 95 % of its peak (a stiff rim still strains, at a fraction of
#: the core's rate, so its displacement keeps growing to the end; the jaws' does not)
PROFILE_BIN_PX = 2.0
PROFILE_MIN_PIXELS = 8
PLATEAU_SHARE = 0.95
#: and the object's width is that of its locked pixels within this share of the shorter end distance from p
#: (1st to 99th percentile across a, plus a margin): the jaws are often wider than the object, and their
#: inner edges, which lie between the ends, would otherwise widen the hull
WIDTH_BAND_SHARE = 0.8
WIDTH_MARGIN_PX = 2.0

#: a pixel's own brightness modulation (no window, lightly smoothed) must reach this SNR for it to count
MIN_MODULATION_SNR = 4.0
MODULATION_SMOOTH_PX = 1.0


#: the transition between a moving and a still texture is as wide as the LK window plus the smoothing (about
#: 3 + 1 + 2 px): parts are eroded by this many px before their strain is judged, and a rigid part is
#: grown back by as much
EDGE_MARGIN_PX = 5

#: a connected part of the phase-locked, non-rigid pixels joins the object when it holds ``keep_fraction`` of
#: the largest part's power *or* at least this many pixels.  Power alone drops the parts that move least, and
#: those are the object's too: the sides of a squeeze (they move by the bulge only), the flat-bottomed
#: regions of a photograph with strong edges (a brick wall, the camera photo's sky), where only the few
#: edges are locked.  On the tune set's failing cells (bench/bench_accuracy.py --set tune, cells 75, 347, 434,
#: 489) parts of 50 px and more lie inside the block (a part outside it is a jaw's remnant, caught as rigid),
#: and taking them raises the raw mask's IoU from 0.02 / 0.75 / 0.70 / 0.70 to 0.75 / 0.89 / 0.81 / 0.88; a
#: 50 px part (a 7x7 patch, the size of the LK window) at smoothed SNR >= 8 does not happen by chance
MIN_PART_PX = 50


@dataclass(frozen=True)
class ObjectMask:
    """The object's pixels and the maps they were chosen from.

    Attributes
    ----------
    mask : ndarray, shape (rows, cols), bool
        The object (all False when nothing is phase-locked).
    snr : ndarray, shape (rows, cols)
        Smoothed phase-locked SNR (1 ~ noise).
    locked : ndarray, shape (rows, cols), bool
        Pixels above ``min_snr`` (rigid ones included).
    rigid : ndarray, shape (rows, cols), bool
        Phase-locked pixels left out as rigid.
    modulated : ndarray, shape (rows, cols), bool
        Pixels whose own brightness is modulated at the harmonics (the
        trustworthy ones to fit a model of the motion on).
    """

    mask: np.ndarray
    snr: np.ndarray
    locked: np.ndarray
    rigid: np.ndarray
    modulated: np.ndarray


def _local_strain(field: np.ndarray, weights: np.ndarray, sigma: float) -> np.ndarray:
    """Frobenius norm of the local Jacobian of a (rows, cols, 2) field, by weighted local affine regression.

    At each pixel, ``field ~ a + B (x_j - x)`` over a Gaussian window of
    ``sigma`` px, each neighbour weighted by ``weights`` (normalized
    convolution): a uniform jaw, whose displacement is only measured along its
    edges, is fitted from those edges alone and shows no strain, where a
    plain derivative would see the step from its edges to its unmeasured
    interior.
    """
    radius = int(math.ceil(3.0 * sigma))
    r = np.arange(-radius, radius + 1, dtype=np.float64)
    g = np.exp(-0.5 * (r / sigma) ** 2)
    kernels = {0: g, 1: r * g, 2: r * r * g}

    def moment(image: np.ndarray, px: int, py: int) -> np.ndarray:
        return cv2.sepFilter2D(image.astype(np.float64), cv2.CV_64F, kernels[px], kernels[py],
                               borderType=cv2.BORDER_CONSTANT)

    w = weights.astype(np.float64)
    m = np.empty(w.shape + (3, 3))
    m[..., 0, 0], m[..., 0, 1], m[..., 0, 2] = moment(w, 0, 0), moment(w, 1, 0), moment(w, 0, 1)
    m[..., 1, 1], m[..., 1, 2], m[..., 2, 2] = moment(w, 2, 0), moment(w, 1, 1), moment(w, 0, 2)
    m[..., 1, 0], m[..., 2, 0], m[..., 2, 1] = m[..., 0, 1], m[..., 0, 2], m[..., 1, 2]
    m += np.eye(3) * (1e-9 * float(m[..., 0, 0].max()) + 1e-30)
    total = np.zeros(w.shape)
    for c in range(2):
        wf = w * field[..., c]
        rhs = np.stack([moment(wf, 0, 0), moment(wf, 1, 0), moment(wf, 0, 1)], axis=-1)
        theta = np.linalg.solve(m, rhs[..., None])[..., 0]
        total += theta[..., 1] ** 2 + theta[..., 2] ** 2
    return np.sqrt(total)


def _past_the_ends(inphase: np.ndarray, locked: np.ndarray, center: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Locked pixels beyond the object's ends along a: where the axial displacement stops growing.

    A squeeze's axial displacement grows with the distance ``s`` from p
    along a up to the object's ends; the jaws beyond them move as the ends
    do, a plateau.  Per side, the profile is the median of
    ``|u . a|`` over the locked pixels in 2 px bins of ``s``; the object ends
    where it first reaches ``PLATEAU_SHARE`` of its largest value.  Pixels
    wider than the object's middle section are dropped too (jaws wider than
    the object).
    """
    y, x = np.nonzero(locked)
    s = (x - center[0]) * axis[0] + (y - center[1]) * axis[1]
    along = np.abs(inphase[y, x, 0] * axis[0] + inphase[y, x, 1] * axis[1])
    beyond = np.zeros(locked.shape, bool)
    ends: list[float] = []
    for side in (1.0, -1.0):
        sel = side * s > 0
        if sel.sum() < 3 * PROFILE_MIN_PIXELS:
            continue
        dist = side * s[sel]
        bins = (dist // PROFILE_BIN_PX).astype(int)
        counts = np.bincount(bins)
        profile = np.full(counts.size, np.nan)
        for b in np.flatnonzero(counts >= PROFILE_MIN_PIXELS):
            profile[b] = np.median(along[sel][bins == b])
        if not np.any(np.isfinite(profile)):
            continue
        end = int(np.flatnonzero(profile >= PLATEAU_SHARE * np.nanmax(profile))[0])
        past = np.flatnonzero(sel)[bins > end + 1]
        beyond[y[past], x[past]] = True
        ends.append(end * PROFILE_BIN_PX)
    if len(ends) == 2:  # the jaws reach past the object's sides: keep its width, taken between the ends
        across = -(x - center[0]) * axis[1] + (y - center[1]) * axis[0]
        middle = np.abs(s) < WIDTH_BAND_SHARE * min(ends)
        if middle.sum() >= 3 * PROFILE_MIN_PIXELS:
            low, high = np.percentile(across[middle], [1.0, 99.0])
            outside = (across < low - WIDTH_MARGIN_PX) | (across > high + WIDTH_MARGIN_PX)
            beyond[y[outside], x[outside]] = True
    return beyond


#: :func:`mean_position_mask`: how far the found boundary lies past the mean position besides the motion's
#: own swing, px.  The LK window (sigma 2 px), the pre-smoothing (1 px) and the camera's PSF spread a moving
#: side over the still background beside it, and round the displacement profile where an end meets its jaw
#: (so its plateau starts early, which the profile's 2-bin margin makes up for): at 0.4 px deflection, where
#: the swing is negligible, the tune set's masks are 2-3 px too wide at the sides (bench/bench_accuracy.py
#: --set tune, cell 197); 1.5 px is the lower end, since the spread shrinks where the background's texture
#: is stronger than the object's
EDGE_SPREAD_PX = 1.5

#: the correction is dropped when it would leave less than this share of the mask (a thin object, e.g. a
#: vibrating string, is all boundary: eroding it would remove it)
MIN_KEPT_SHARE = 0.5

#: the boundary's normal is the gradient of the signed distance smoothed by this much (px): a hull's
#: corners and a ragged edge's steps would otherwise turn it pixel by pixel
NORMAL_SMOOTH_PX = 1.5


#: :func:`beyond_the_jaws`: a jaw's inner edge is this percentile of its rigid pixels' distance along a (a
#: robust minimum), from at least this many rigid pixels (fewer make no edge)
RIGID_EDGE_PERCENTILE = 2.0
MIN_RIGID_PX = 20


def beyond_the_jaws(mask: np.ndarray, rigid: np.ndarray, center: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Pixels past the inner edge of the rigid part at either end of the mask along a, (rows, cols) bool.

    The object's convex hull can reach across a jaw whose edges were found
    rigid when a few locked pixels lie beyond it (the frame's border, a
    shadow's edge on the jaw).  ``mask``, ``rigid``: (rows, cols) bool;
    ``center``, ``axis``: p (px) and the unit a, (2,) (x, y).  Per end, the rigid pixels in the outer half of the mask's reach give the
    jaw's inner edge (:data:`RIGID_EDGE_PERCENTILE`), plus
    :data:`EDGE_MARGIN_PX`, by which a rigid core is grown into the object.
    """
    rows, cols = mask.shape
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float64)
    sigma = (x - center[0]) * axis[0] + (y - center[1]) * axis[1]
    beyond = np.zeros(mask.shape, bool)
    for side in (1.0, -1.0):
        reach = float(np.max(side * sigma[mask], initial=0.0))
        s = side * sigma[rigid]
        s = s[s > 0.5 * reach]
        if reach > 0 and s.size >= MIN_RIGID_PX:
            beyond |= side * sigma >= float(np.percentile(s, RIGID_EDGE_PERCENTILE)) + EDGE_MARGIN_PX
    return beyond


#: :func:`between_the_jaws`: the object's own motion outlines it only where its texture carries that motion above
#: the noise; a flat or faint texture at a small deflection leaves just the jaws' edges phase-locked (their
#: contrast against the object and the table is the strongest in the scene), and the hull of the few non-rigid
#: pixels left is a sliver.  The two jaws still say where the object is: between their inner edges, across
#: the width they share.  When the hull covers less than this share of that region it is replaced by it (a
#: well-outlined object covers all of it but the jaws' overhang: about 0.87 for photo_squeeze's jaws, 15 % of
#: the half width wider on each side; on bench/bench_accuracy.py --set tune --quick only cells 69, 107 and
#: 138 changed, their IoU from 0.00 / 0.00 / 0.48 to 0.85 / 0.86 / 0.86)
MIN_JAW_REGION_COVER = 0.5

#: two rigid groups are jaws when their extents along the motion do not overlap: each group's pixels up to
#: this percentile (from the other's side) lie beyond the other's
JAW_SEPARATION_PERCENTILE = 10.0

#: a profile bin along a holds a jaw's edge when it has at least this share of the fullest bin's rigid pixels
#: (an edge across the whole jaw fills its bins; rigid bits inside the object, e.g. an oblique line of its
#: texture or its stiff rim, fill a bin only partly: tune cell 230 had its inner edges found mid-block)
JAW_BIN_SHARE = 0.5


def _edge_across(along: np.ndarray, inner_side: float) -> float:
    """The inner edge of a jaw from its rigid pixels' positions along a, px: the innermost full profile bin.

    A jaw's edges run straight across a, so the :data:`PROFILE_BIN_PX` bins
    of ``along`` that hold them are full; rigid pixels carried along inside
    the object (its stiff rim, an oblique line of its texture) fill a bin
    only partly.  ``inner_side`` is +1 when the object lies at larger
    ``along``, -1 at smaller.
    """
    s = inner_side * along
    bins = np.floor((s - s.min()) / PROFILE_BIN_PX).astype(int)
    counts = np.bincount(bins)
    full = np.flatnonzero(counts >= JAW_BIN_SHARE * counts.max())
    return inner_side * (float(s.min()) + (int(full[-1]) + 1) * PROFILE_BIN_PX)


def between_the_jaws(rigid: np.ndarray, inphase: np.ndarray, structure: np.ndarray) -> np.ndarray | None:
    """The region between two rigid parts that move against each other (the jaws), (rows, cols) bool; or None.

    The rigid pixels are split by the sign of their in-phase displacement
    along its principal direction ``a`` (the jaws move in antiphase; a still
    or rigidly carried part moves with one of them).  Each pixel's
    displacement ``u`` counts as ``S u / sqrt(tr S)`` (``S``: the structure
    tensor): along a straight edge only the component across it is measured
    (the aperture problem), and the solve's value along it is noise.  The
    two groups are jaws when each holds at least :data:`MIN_PART_PX` pixels and they lie apart
    along ``a`` (:data:`JAW_SEPARATION_PERCENTILE`).  The region runs from one
    group's inner edge to the other's (its innermost full profile bin, see
    :data:`JAW_BIN_SHARE`) and across ``a`` over the range both groups
    share (their 1st to 99th percentiles), each group's pixels taken on its
    own side of the midpoint between the groups' medians.

    Parameters
    ----------
    rigid : ndarray, shape (rows, cols), bool
        The phase-locked pixels found rigid.
    inphase : ndarray, shape (rows, cols, 2)
        The first harmonic's in-phase displacement (x, y), px.
    structure : ndarray, shape (rows, cols, 2, 2)
        The structure tensor of the mean image the displacement was solved with, grey^2/px^2.

    Returns
    -------
    ndarray, shape (rows, cols), bool, or None
        None when the rigid pixels are not two such groups.
    """
    y, x = np.nonzero(rigid)
    if y.size < 2 * MIN_PART_PX:
        return None
    tensor = structure[y, x].astype(np.float64)
    measured = np.einsum("mij,mj->mi", tensor, inphase[y, x].astype(np.float64))
    measured /= np.sqrt(np.maximum(tensor[:, 0, 0] + tensor[:, 1, 1], 1e-12))[:, None]
    _, vectors = np.linalg.eigh(measured.T @ measured)
    axis = vectors[:, -1]  # the direction the rigid parts move in
    normal = np.array([-axis[1], axis[0]])
    motion = measured @ axis
    along = x * axis[0] + y * axis[1]
    across = x * normal[0] + y * normal[1]
    groups = [motion > 0, motion < 0]
    if min(int(np.count_nonzero(g)) for g in groups) < MIN_PART_PX:
        return None
    low, high = sorted(groups, key=lambda g: float(np.median(along[g])))
    apart = (np.percentile(along[low], 100.0 - JAW_SEPARATION_PERCENTILE)
             < np.percentile(along[high], JAW_SEPARATION_PERCENTILE))
    if not apart:
        return None
    # each jaw's inner edge from its own half (a few pixels carried with one jaw can lie near the other)
    middle = 0.5 * (float(np.median(along[low])) + float(np.median(along[high])))
    low, high = low & (along < middle), high & (along > middle)
    low_inner = _edge_across(along[low], inner_side=1.0)
    high_inner = _edge_across(along[high], inner_side=-1.0)
    if high_inner <= low_inner:
        return None
    left = max(float(np.percentile(across[g], 1.0)) for g in (low, high))
    right = min(float(np.percentile(across[g], 99.0)) for g in (low, high))
    if right - left < 2 * EDGE_MARGIN_PX:
        return None
    rows, cols = rigid.shape
    gy, gx = np.mgrid[0:rows, 0:cols].astype(np.float64)
    s = gx * axis[0] + gy * axis[1]
    t = gx * normal[0] + gy * normal[1]
    return (s > low_inner) & (s < high_inner) & (t >= left) & (t <= right)


#: :func:`fitted_pixels`: a model of the displacement is fitted on the pixels whose own brightness is modulated
#: when they are at least this share of the object (a textured object); a faint or sparsely textured one keeps
#: all its pixels
TRUSTED_SHARE = 0.25


def fitted_pixels(mask: np.ndarray, modulated: np.ndarray) -> np.ndarray:
    """The pixels of ``mask`` a displacement model is fitted on, (rows, cols) bool.

    Those whose own brightness is modulated (:attr:`ObjectMask.modulated`),
    not just lent motion by the LK window's halo around a moving edge (an
    object's side sweeping over the still background), when they are at
    least :data:`TRUSTED_SHARE` of the mask; else the whole mask.
    """
    trusted = mask & modulated
    return trusted if np.count_nonzero(trusted) >= TRUSTED_SHARE * np.count_nonzero(mask) else mask


def _signed_distance(mask: np.ndarray) -> np.ndarray:
    """Distance to the mask's boundary, px: > 0 inside, < 0 outside (pixel centres, +-0.5 at the boundary)."""
    inside = ndimage.distance_transform_edt(mask)
    outside = ndimage.distance_transform_edt(~mask)
    return np.where(mask, inside - 0.5, 0.5 - outside)


def mean_position_mask(mask: np.ndarray, first_harmonic: np.ndarray, axis_xy: np.ndarray,
                       spread_px: float = EDGE_SPREAD_PX) -> np.ndarray:
    """The object at its mean position, from the mask :func:`object_mask` finds.

    Over a cycle the sides of a squeezed object bulge out and its ends move
    in.  Motion against a still background is found wherever the object
    ever is, so a side of the mask lies at its outermost position; the ends
    are found where the displacement profile reaches the jaws' plateau, at
    their innermost.  The mean position lies half a swing from each, and
    the first harmonic's amplitude ``|D_1 . n|`` (n: the boundary's normal)
    is that half swing for a squeeze that goes from rest to full and back.
    The sides (normal across a) are moved in by it plus ``spread_px`` (the
    estimator's own spread of a moving edge over a still background), the
    ends (normal along a) out by it, boundaries between by the shares
    ``1 - (n . a)^2`` and ``(n . a)^2``.

    Parameters
    ----------
    mask : ndarray, shape (rows, cols), bool
        The object as found.
    first_harmonic : ndarray, shape (rows, cols, 2), complex
        A smooth model of the first harmonic's displacement ``D_1``, px
        (e.g. :meth:`palpate.perception.squeeze_model.DisplacementModel.evaluate`).
    axis_xy : ndarray, shape (2,)
        The squeeze axis a (unit).
    spread_px : float
        See :data:`EDGE_SPREAD_PX`.

    Returns
    -------
    ndarray, shape (rows, cols), bool
        The corrected mask (the input when the correction would leave less
        than :data:`MIN_KEPT_SHARE` of it).
    """
    mask = np.asarray(mask, bool)
    if not np.any(mask):
        return mask
    distance = _signed_distance(mask)
    gy, gx = np.gradient(ndimage.gaussian_filter(distance, NORMAL_SMOOTH_PX))
    norm = np.hypot(gx, gy) + 1e-12
    nx, ny = -gx / norm, -gy / norm  # outward normal of the boundary nearest each pixel
    along = (nx * axis_xy[0] + ny * axis_xy[1]) ** 2
    d1 = np.asarray(first_harmonic)
    swing = np.abs(d1[..., 0] * nx + d1[..., 1] * ny)
    swing = np.minimum(swing, float(swing[mask].max()))  # a polynomial model grows without bound outside
    # > 0 erodes (the sides: swing and spread), < 0 grows (the ends: the swing; the plateau's own rounding is
    # already made up for by the profile's margin, see _past_the_ends)
    corrected = distance > (swing + spread_px) * (1.0 - along) - swing * along
    if np.count_nonzero(corrected) < MIN_KEPT_SHARE * np.count_nonzero(mask):
        return mask
    return corrected


def object_mask(
    lockin: LockinDisplacement,
    *,
    min_snr: float = 8.0,
    smooth_px: float = 2.0,
    strain_px: float = 6.0,
    rigid_share: float = 0.15,
    keep_fraction: float = 0.2,
    edge_px: float = 9.0,
    edge_share: float = 0.25,
    max_unexplained: float = 0.5,
    exclude: np.ndarray | None = None,
    center_xy: np.ndarray | None = None,
    axis_xy: np.ndarray | None = None,
) -> ObjectMask:
    """The squeezed object's pixels (see the module docstring).

    Parameters
    ----------
    lockin : LockinDisplacement
    min_snr : float
        Smoothed phase-locked SNR a pixel needs (noise ~ 1).
    smooth_px : float
        Smoothing of the SNR, px.
    strain_px : float
        Gaussian derivative scale of the strain, px.
    rigid_share : float
        A moving pixel whose strain is below this share of the median strain
        of the phase-locked pixels is rigid.
    keep_fraction : float
        Parts with less than this share of the largest part's power are dropped, unless they hold
        :data:`MIN_PART_PX` pixels.
    edge_px, edge_share : float
        A pixel also needs ``edge_share`` of the largest power within
        ``edge_px``: the LK window and the smoothing spread a strongly moving
        edge's power outward, where a fixed SNR threshold would be met far
        outside the object (an SNR of 1e5 inside stays above 8 for 4 sigma).
    max_unexplained : float
        A pixel whose harmonic brightness change is more than this share
        unexplained by motion (:meth:`LockinDisplacement.unexplained`) is an
        occlusion edge or a flicker, not the object's texture moving.
    exclude : ndarray, shape (rows, cols), bool, optional
        Pixels known not to be the object (e.g. where the loop knows the jaws are).
    center_xy, axis_xy : ndarray, shape (2,), optional
        p (px) and a to cut the ends and the width in (both or neither); default: estimated from the
        phase-locked pixels' raw displacement.  A second pass with the p and a of a smooth model of the
        displacement cuts straighter: a few degrees off in a, the width band misses a jaw's overhang.

    Returns
    -------
    ObjectMask
    """
    snr = lockin.snr(smooth_px)
    power = cv2.GaussianBlur(lockin.harmonic_power().astype(np.float32), (0, 0), smooth_px)
    side = 2 * int(round(edge_px)) + 1
    nearby_peak = cv2.dilate(power, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (side, side)))
    # the LK window lends a moving edge's motion to the still pixels beside it; only pixels whose own
    # brightness is modulated at the harmonics are the object's (its flat inside is taken in by the hull)
    modulated = cv2.GaussianBlur(lockin.modulation, (0, 0), MODULATION_SMOOTH_PX) >= MIN_MODULATION_SNR
    locked = ((snr >= min_snr) & (power >= edge_share * nearby_peak) & (lockin.unexplained() <= max_unexplained)
              & modulated)
    if exclude is not None:
        locked &= ~np.asarray(exclude, bool)
    empty = np.zeros(snr.shape, bool)
    if not np.any(locked):
        return ObjectMask(empty, snr, locked, empty, modulated)
    first = lockin.amplitude[0].astype(np.complex128)
    inphase = np.real(first * np.exp(-1j * global_phase(first, locked)))
    # strain is judged on the cores of the locked parts: where a moving part borders a still one the LK
    # window blends both, a steep transition that looks like strain (a thin jaw would be all transition)
    margin = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * EDGE_MARGIN_PX + 1,) * 2)
    core = cv2.erode(locked.astype(np.uint8), margin).astype(bool)
    if not np.any(core):
        core = locked
    trace = lockin.structure[..., 0, 0] + lockin.structure[..., 1, 1]
    strain = _local_strain(inphase, np.where(core, trace, 0.0), strain_px)
    reference = float(np.median(strain[core]))
    rigid_core = core & (strain < rigid_share * reference)
    rigid = locked & cv2.dilate(rigid_core.astype(np.uint8), margin).astype(bool)
    frame = None if center_xy is None or axis_xy is None else (np.asarray(center_xy, np.float64).reshape(2),
                                                                 np.asarray(axis_xy, np.float64).reshape(2))
    if np.count_nonzero(locked & ~rigid) >= 3 * PROFILE_MIN_PIXELS:
        try:
            if frame is None:
                shape = squeeze_geometry(lockin.flow_fit().amplitude(1), locked & ~rigid)
                frame = (shape.center_xy, shape.axis_xy)
            rigid |= _past_the_ends(inphase, locked & ~rigid, *frame)
        except InputError:
            frame = None
    body = locked & ~rigid
    mask = significant_hull(body, power, keep_fraction, MIN_PART_PX) if np.any(body) else empty
    if frame is not None:  # the hull may reach across a jaw (a locked part along its inner edge)
        mask &= ~beyond_the_jaws(mask, rigid, *frame)
    jaws_region = between_the_jaws(rigid, inphase, lockin.structure)
    if jaws_region is not None and (np.count_nonzero(mask & jaws_region)
                                    < MIN_JAW_REGION_COVER * np.count_nonzero(jaws_region)):
        mask = jaws_region  # the object's motion is too weak to outline it; the jaws bound it
    if exclude is not None:
        mask &= ~np.asarray(exclude, bool)
    return ObjectMask(mask, snr, locked, rigid, modulated)
