"""``palpate simulate``: render a squeeze video of a catalogue object with its ground truth.

Writes, into a new folder ``--out``:

- ``video.mkv``: grey frames, FFV1 (lossless; OpenCV reads them back bit-exactly),
- ``truth.npz``: ``flow`` (n-1, rows, cols, 2) float32 px/frame ([..., 0] = u
  = +x, [..., 1] = v = +y), ``center_xy`` (2,), ``axis_xy`` (2,), ``mask``
  (rows, cols) bool, ``nu`` (n-1,), ``nu_deformation`` (n-1,; jitter left
  out), ``stimulus_mm`` (n,), ``compression_mm``
  (n,), ``jitter_xy`` (n, 2), ``fps``, ``period_frames``, ``px_per_mm``,
  ``bulge_ratio``,
- ``video.yaml``: the clip's metadata (:mod:`palpate.sensing.clip_meta`):
  period, fps, size, the stimulus, the object and fill level as labels, the
  ground truth's summary (``truth``: median nu, p, a, px/mm, ...) and the
  render settings (``extra``), so ``palpate analyze video.mkv`` needs no
  ``--period-frames``.  (Folders simulated before hold ``meta.yaml``, still read.)

The folder is assembled in a temporary folder next to it and renamed into
place only when complete, so a failure leaves nothing half-written.
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import shutil
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np

from palpate.errors import UserError
from palpate.mocks.render import SimulatedClip, render_clip
from palpate.policy.cli.arguments import parse_size
from palpate.mocks.catalogue import get_object
from palpate.jsonable import to_plain
from palpate.sensing.clip_meta import ClipLabels, ClipMeta, ClipStimulus, meta_path_for, write_clip_meta
from palpate.sensing.video_writer import LOSSLESS_FOURCC, verify_lossless, write_video

log = logging.getLogger(__name__)

VIDEO_NAME = "video.mkv"
TRUTH_NAME = "truth.npz"
META_NAME = meta_path_for(VIDEO_NAME).name
#: keys of the description that have a place of their own in the clip metadata
_PLACED = ("object", "fill_index", "fill_ml", "amplitude_mm", "amplitude_is", "period_frames", "frames", "size", "fps",
           "truth", "files")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--object", default="F2", help="catalogue name (F1 F2 C1..C4 B1 B2 T1 RIGID CLAY), default F2")
    parser.add_argument("--amplitude-mm", type=float, default=0.3, help="stimulus amplitude A, mm (default 0.3)")
    parser.add_argument("--period-frames", type=float, default=16.0, help="stimulus period T, frames (default 16)")
    parser.add_argument("--frames", type=int, default=243, help="number of frames (default 243)")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR", help="new output folder")
    parser.add_argument("--fill", type=int, default=None, help="fill level index of a container (0 = empty)")
    parser.add_argument("--noise", type=float, default=2.0, help="sensor noise sigma, grey levels (default 2)")
    parser.add_argument("--seed", type=int, default=0, help="seed of textures, jitter and noise (default 0)")
    parser.add_argument("--size", default="640x480", metavar="WxH", help="frame size, even sides (default 640x480)")
    parser.add_argument("--fps", type=float, default=60.0, help="frame rate, Hz (default 60)")
    parser.add_argument("--tilt-deg", type=float, default=0.0, help="camera tilt: axis rotation from vertical, deg")
    parser.add_argument("--distractor-period", type=float, default=None, metavar="FRAMES",
                        help="add a distractor moving with this period, frames")
    parser.add_argument("--drive-stiffness", type=float, default=None, metavar="N_PER_MM",
                        help="treat A as drive travel through a spring of this stiffness (default: A is compression)")
    parser.add_argument("--overwrite", action="store_true", help="replace --out if it exists")


def check_arguments(args: argparse.Namespace) -> None:
    """Reject bad input before anything is written (ValueError naming the option); parses ``--size``."""
    if isinstance(args.size, str):
        args.size = parse_size(args.size)
    try:
        spec = get_object(args.object)
    except ValueError as exc:
        raise UserError(f"--object: {exc}") from None
    try:
        spec.check_fill(args.fill)
    except ValueError as exc:
        raise UserError(f"--fill: {exc}") from None
    if not (math.isfinite(args.amplitude_mm) and args.amplitude_mm >= 0):
        raise UserError(f"--amplitude-mm must be a finite number >= 0, got {args.amplitude_mm}")
    if not (math.isfinite(args.period_frames) and args.period_frames >= 2):
        raise UserError(f"--period-frames must be at least 2 frames, got {args.period_frames}")
    if args.frames < 2:
        raise UserError(f"--frames must be at least 2, got {args.frames}")
    if not (math.isfinite(args.fps) and args.fps > 0):
        raise UserError(f"--fps must be > 0, got {args.fps}")
    if not (math.isfinite(args.noise) and args.noise >= 0):
        raise UserError(f"--noise must be >= 0 grey levels, got {args.noise}")
    if not (math.isfinite(args.tilt_deg) and -90 <= args.tilt_deg <= 90):
        raise UserError(f"--tilt-deg must be within -90..90, got {args.tilt_deg}")
    if args.distractor_period is not None and not args.distractor_period >= 2:
        raise UserError(f"--distractor-period must be at least 2 frames, got {args.distractor_period}")
    if args.drive_stiffness is not None and not (math.isfinite(args.drive_stiffness) and args.drive_stiffness > 0):
        raise UserError(f"--drive-stiffness must be > 0 N/mm, got {args.drive_stiffness}")
    out = Path(args.out)
    if out.exists() and not args.overwrite:
        if not out.is_dir() or any(out.iterdir()):
            raise UserError(f"--out {out}: already exists (choose a new folder or pass --overwrite)")


def write_truth(path: Path, clip: SimulatedClip) -> float:
    """Write the ground truth as ``.npz``; the flow is streamed frame by frame (never all in memory).

    Returns
    -------
    float
        The largest flow component, px/frame.
    """
    small = {
        "center_xy": clip.center_xy,
        "axis_xy": clip.axis_xy,
        "mask": clip.mask,
        "nu": clip.nu,
        "nu_deformation": clip.nu_deformation,
        "stimulus_mm": clip.stimulus_mm,
        "compression_mm": clip.compression_mm,
        "jitter_xy": np.array([pose.jitter_xy for pose in clip.poses]),
        "fps": np.float64(clip.fps),
        "period_frames": np.float64(clip.period_frames),
        "px_per_mm": np.float64(clip.px_per_mm),
        "bulge_ratio": np.float64(clip.bulge_ratio),
    }
    n_flow = len(clip.poses) - 1
    rows, cols = clip.video.shape[1:]
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1, allowZip64=True) as archive:
        for name, value in small.items():
            with archive.open(f"{name}.npy", "w") as handle:
                np.lib.format.write_array(handle, np.asarray(value), allow_pickle=False)
        with archive.open("flow.npy", "w", force_zip64=True) as handle:
            header = {"descr": np.lib.format.dtype_to_descr(np.dtype("<f4")), "fortran_order": False,
                      "shape": (n_flow, rows, cols, 2)}
            np.lib.format.write_array_header_1_0(handle, header)
            peak = 0.0
            for k in range(n_flow):
                flow = clip.flow_pair(k).astype("<f4", copy=False)
                peak = max(peak, float(np.abs(flow).max()))
                handle.write(flow.tobytes())
    return peak


def _meta(args: argparse.Namespace, clip: SimulatedClip, seconds: float, peak_flow: float) -> dict[str, Any]:
    spec = get_object(args.object)
    finite_nu = clip.nu[np.isfinite(clip.nu)]
    cols, rows = args.size
    return {
        "object": spec.name,
        "description": spec.description,
        "fill_index": spec.check_fill(args.fill),
        "fill_ml": spec.fill_ml(args.fill),
        "amplitude_mm": float(args.amplitude_mm),
        "amplitude_is": "drive travel" if args.drive_stiffness is not None else "compression",
        "drive_stiffness_n_per_mm": args.drive_stiffness,
        "period_frames": float(args.period_frames),
        "frames": int(args.frames),
        "size": {"width": cols, "height": rows},
        "fps": float(args.fps),
        "noise_sigma": float(args.noise),
        "seed": int(args.seed),
        "tilt_deg": float(args.tilt_deg),
        "distractor_period_frames": args.distractor_period,
        "px_per_mm": float(clip.px_per_mm),
        "center_xy": [float(v) + 0.0 for v in clip.center_xy],
        "axis_xy": [float(v) + 0.0 for v in clip.axis_xy],
        "bulge_ratio": float(clip.bulge_ratio),
        "truth": {
            "nu_median": float(np.median(finite_nu)) if finite_nu.size else None,
            "peak_flow_px_per_frame": peak_flow,
            "peak_compression_mm": float(clip.compression_mm.max()),
            "mask_pixels": int(clip.mask.sum()),
        },
        "files": {"video": VIDEO_NAME, "codec": LOSSLESS_FOURCC, "truth": TRUTH_NAME},
        "object_spec": to_plain(spec),
        "render_seconds": round(seconds, 3),
    }


def clip_meta(meta: dict[str, Any]) -> ClipMeta:
    """The clip metadata file's content for a simulation described by ``meta`` (:func:`simulate`'s result)."""
    size = meta["size"]
    truth = dict(meta["truth"])
    truth.update({k: meta[k] for k in ("center_xy", "axis_xy", "px_per_mm", "bulge_ratio")})
    truth["file"] = TRUTH_NAME
    return ClipMeta(
        source="simulated",
        video=VIDEO_NAME,
        frames=meta["frames"],
        fps=meta["fps"],
        size=(size["width"], size["height"]),
        period_frames=meta["period_frames"],
        stimulus=ClipStimulus(amplitude_mm=meta["amplitude_mm"], amplitude_is=meta["amplitude_is"]),
        labels=ClipLabels(object=meta["object"], fill_index=meta["fill_index"], fill_ml=meta["fill_ml"]),
        truth=truth,
        files={"video": VIDEO_NAME, "truth": TRUTH_NAME, "meta": META_NAME},
        extra={"codec": meta["files"]["codec"],
               **{k: v for k, v in meta.items() if k not in _PLACED and k not in truth}},
    )


def _missing_ancestors(folder: Path) -> list[Path]:
    missing = []
    while not folder.exists():
        missing.append(folder)
        folder = folder.parent
    return missing


def simulate(args: argparse.Namespace) -> dict[str, Any]:
    """Check the arguments, render, and write the output folder atomically; returns the metadata."""
    check_arguments(args)
    target = Path(args.out).absolute()
    parent = target.parent
    created = _missing_ancestors(parent)
    try:
        parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".partial", dir=parent))
        staging.chmod(0o777 & ~_umask())  # mkdtemp makes it private; the result is an ordinary folder
    except OSError as exc:
        for folder in created:
            _remove_quietly(folder)
        raise OSError(f"--out {args.out}: cannot write in {parent} ({exc.strerror or exc})") from None
    try:
        start = time.perf_counter()
        clip = render_clip(
            get_object(args.object),
            fill_index=args.fill,
            amplitude_mm=args.amplitude_mm,
            period_frames=args.period_frames,
            n_frames=args.frames,
            size=args.size,
            fps=args.fps,
            noise_sigma=args.noise,
            seed=args.seed,
            tilt_deg=args.tilt_deg,
            drive_stiffness_n_per_mm=args.drive_stiffness,
            distractor_period_frames=args.distractor_period,
        )
        seconds = time.perf_counter() - start
        write_video(staging / VIDEO_NAME, clip.video, args.fps)
        verify_lossless(staging / VIDEO_NAME, clip.video)
        peak_flow = write_truth(staging / TRUTH_NAME, clip)
        meta = _meta(args, clip, seconds, peak_flow)
        write_clip_meta(staging / META_NAME, clip_meta(meta))
        _move_into_place(staging, target)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        for folder in created:
            _remove_quietly(folder)
        raise
    meta["out"] = str(target)
    return meta


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _remove_quietly(folder: Path) -> None:
    try:
        folder.rmdir()
    except OSError:
        log.debug("could not remove %s", folder)


def _move_into_place(staging: Path, target: Path) -> None:
    """Rename the finished staging folder to the target (replacing an old one)."""
    if not target.exists():
        os.replace(staging, target)
        return
    if not target.is_dir():
        raise UserError(f"--out {target}: is a file, not a folder")
    old = Path(tempfile.mkdtemp(prefix=f".{target.name}.", suffix=".old", dir=target.parent))
    old.rmdir()
    target.rename(old)
    os.replace(staging, target)
    shutil.rmtree(old, ignore_errors=True)


def describe(meta: dict[str, Any]) -> list[str]:
    """Lines telling what a simulation wrote."""
    size = meta["size"]
    truth = meta["truth"]
    fill = "" if meta["fill_index"] is None else f", fill {meta['fill_index']} ({meta['fill_ml']:.0f} mL)"
    nu = "n/a" if truth["nu_median"] is None else f"{truth['nu_median']:.3f}"
    return [
        f"wrote {meta['out']}",
        f"  {VIDEO_NAME}: {meta['frames']} frames {size['width']}x{size['height']} at {meta['fps']:g} fps, "
        f"{meta['files']['codec']} lossless (verified)",
        f"  {TRUTH_NAME}: flow, p, a, mask, nu, stimulus;  {META_NAME}",
        f"  object {meta['object']}{fill}: A = {meta['amplitude_mm']:g} mm ({meta['amplitude_is']}), "
        f"T = {meta['period_frames']:g} frames, {meta['px_per_mm']:.2f} px/mm",
        f"  truth: nu median {nu}, peak flow {truth['peak_flow_px_per_frame']:.3f} px/frame, "
        f"peak compression {truth['peak_compression_mm']:.3f} mm; rendered in {meta['render_seconds']:.1f} s",
    ]


def run(args: argparse.Namespace) -> int:
    meta = simulate(args)
    for line in describe(meta):
        print(line)
    return 0
