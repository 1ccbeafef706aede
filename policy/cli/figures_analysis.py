"""Figures of one analysis as seed 000 shows them (Figs 5-9), written as PNG files."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from palpate.drivers import require_extra
from palpate.perception.decomposition import COMPONENTS, decompose, unit_fields
from palpate.perception.matched_filter import matched_filter
from palpate.perception.pipeline import AnalysisResult
from palpate.perception.preprocess import clahe
from palpate.perception.statistics import running_mean

__all__ = ["write_analysis_figures", "render_analysis_figures", "flow_figure_frame", "FIGURE_FILES"]

log = logging.getLogger(__name__)

_LABELS = {
    "par_p": "V∥p: toward p",
    "perp_p": "V⊥p: around p",
    "par_a": "V∥a: inward along a",
    "perp_a": "V⊥a: away from a",
}


def flow_figure_frame(result: AnalysisResult) -> int:
    """The flow frame Fig. 5 shows: the largest mean |V| in the ROI (the moment of compression or release)."""
    return int(np.argmax(result.frame_stats.total_abs))


def _fig_flow(plt, result: AnalysisResult, path: Path) -> None:
    k = flow_figure_frame(result)
    flow = result.flow.flow[k]
    rows, cols = flow.shape[:2]
    step = max(4, min(rows, cols) // 24)
    y, x = np.mgrid[step // 2 : rows : step, step // 2 : cols : step]
    keep = result.mask[y, x]
    fig, ax = plt.subplots(figsize=(6, 6 * rows / cols + 0.6))
    ax.imshow(result.video[k], cmap="gray")
    ax.quiver(x[keep], y[keep], flow[y, x, 0][keep], flow[y, x, 1][keep], color="red", angles="xy", scale_units="xy")
    rx, ry, rw, rh = result.roi
    ax.add_patch(plt.Rectangle((rx - 0.5, ry - 0.5), rw, rh, fill=False, color="yellow", lw=1))
    p, a = result.center_xy, result.axis_xy
    half = 0.25 * min(rows, cols)
    ax.plot([p[0] - half * a[0], p[0] + half * a[0]], [p[1] - half * a[1], p[1] + half * a[1]], color="yellow", lw=1)
    ax.plot(*p, "o", color="red", ms=5)
    ax.set_title(f"Fig. 5: flow at frame {k} (G={result.gain:g}, {result.flow_method}); p, a and ROI in yellow")
    ax.set_axis_off()
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _fig_slice(plt, result: AnalysisResult, path: Path, settings_filter) -> None:
    video = result.video
    n, rows, cols = video.shape
    col = cols // 2
    half = min(32, cols // 2)
    strip = video[:, :, col - half : col + half]
    gain_fig = max(4.0, result.gain)
    panels = [
        ("raw", video[:, :, col]),
        ("equalised (CLAHE)", clahe(video[:, :, col - half : col + half])[:, :, half]),
        ("filtered (G=1)", matched_filter(strip, result.period_frames, settings_filter, gain=1.0)[:, :, half]),
        (f"filtered, G={gain_fig:g}", matched_filter(strip, result.period_frames, settings_filter, gain=gain_fig)[:, :, half]),
    ]
    fig, axes = plt.subplots(1, 4, figsize=(13, 3.4), sharey=True)
    for ax, (title, image) in zip(axes, panels):
        lo, hi = np.percentile(image, [1, 99])
        ax.imshow(image.T, cmap="gray", aspect="auto", vmin=lo, vmax=hi)
        ax.set_title(title)
        ax.set_xlabel("frame n")
    axes[0].set_ylabel(f"row v (column u = {col})")
    fig.suptitle("Fig. 6: spatio-temporal slice", y=1.03)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _fig_fields(plt, result: AnalysisResult, path: Path) -> None:
    from matplotlib.colors import LinearSegmentedColormap

    cmap = LinearSegmentedColormap.from_list("cyan_green", ["cyan", "black", "lime"])
    k = flow_figure_frame(result)
    fields = unit_fields(result.mask.shape, result.center_xy, result.axis_xy)
    parts = decompose(result.flow.flow[k], fields)
    limit = max(float(np.nanpercentile(np.abs(np.stack(list(parts.values())))[:, result.mask], 99)), 1e-12)
    fig, axes = plt.subplots(2, 2, figsize=(9, 7))
    for ax, name in zip(axes.ravel(), COMPONENTS):
        image = np.where(result.mask, parts[name], np.nan)
        im = ax.imshow(image, cmap=cmap, vmin=-limit, vmax=limit)
        ax.set_title(_LABELS[name])
        ax.set_axis_off()
    fig.colorbar(im, ax=axes, shrink=0.8, label="px/frame (green +, cyan -)")
    fig.suptitle(f"Fig. 7: decomposed flow at frame {k}")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _fig_running(plt, result: AnalysisResult, path: Path) -> None:
    stats = result.frame_stats
    fig, axes = plt.subplots(5, 2, figsize=(9, 11), sharex=True)
    for row, name in enumerate(COMPONENTS):
        axes[row, 0].plot(running_mean(stats.signed[name]))
        axes[row, 0].set_ylabel(name)
        axes[row, 1].plot(running_mean(stats.absolute[name]))
    axes[0, 0].set_title("running mean, signed (px/frame)")
    axes[0, 1].set_title("running mean, absolute (px/frame)")
    axes[4, 0].plot(running_mean(stats.total_abs), color="k")
    axes[4, 0].set_ylabel("|V|")
    axes[4, 1].plot(running_mean(stats.total_abs) / result.gain, color="k")
    axes[4, 1].set_ylabel("|V| / G")
    for ax in axes[4]:
        ax.set_xlabel("flow frame")
    fig.suptitle("Fig. 8: running means of the decomposed flow")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def _fig_nu(plt, result: AnalysisResult, path: Path) -> None:
    stats = result.frame_stats
    fig, ax = plt.subplots(figsize=(7, 3.6))
    ax.plot(stats.nu_per_frame, color="0.7", lw=0.8, label="per frame")
    ax.plot(stats.nu_running, color="C0", label="running (paper, eq. 7)")
    if result.nu is not None:
        ax.axhline(result.nu, color="C1", ls="--", label=f"cycle-averaged ν = {result.nu:.3f}")
    ax.set_ylim(0, 1)
    ax.set_xlabel("flow frame")
    ax.set_ylabel("ν")
    ax.legend(loc="lower right")
    ax.set_title("Fig. 9: visual compressibility ratio" + ("" if result.periodic else " (not periodic)"))
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


#: file names of Figs 5-9, in order
FIGURE_FILES = ("fig5_flow.png", "fig6_slice.png", "fig7_fields.png", "fig8_running.png", "fig9_nu.png")


def render_analysis_figures(result: AnalysisResult, settings_filter=None) -> list[tuple[str, bytes]]:
    """Figs 5-9 as PNG bytes in memory (for pages that embed them), named as :data:`FIGURE_FILES`.

    Parameters
    ----------
    result : AnalysisResult
    settings_filter : FilterSettings, optional
        Filter of the Fig. 6 slices (default: Table I values).
    """
    import io

    matplotlib = require_extra("matplotlib", "figures", "figures")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from palpate.perception.matched_filter import FilterSettings

    drawers = (
        lambda buf: _fig_flow(plt, result, buf),
        lambda buf: _fig_slice(plt, result, buf, settings_filter or FilterSettings()),
        lambda buf: _fig_fields(plt, result, buf),
        lambda buf: _fig_running(plt, result, buf),
        lambda buf: _fig_nu(plt, result, buf),
    )
    out = []
    for name, draw in zip(FIGURE_FILES, drawers):
        buf = io.BytesIO()
        draw(buf)  # savefig writes PNG to a file object (matplotlib's default format)
        out.append((name, buf.getvalue()))
    return out


def write_analysis_figures(result: AnalysisResult, out_dir: str | Path, settings_filter=None) -> list[Path]:
    """Write ``fig5_flow.png`` .. ``fig9_nu.png`` into ``out_dir`` (created); return the paths.

    Parameters
    ----------
    result : AnalysisResult
    out_dir : str or Path
    settings_filter : FilterSettings, optional
        Filter of the Fig. 6 slices (default: Table I values).
    """
    matplotlib = require_extra("matplotlib", "figures", "figures")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from palpate.perception.matched_filter import FilterSettings

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / name for name in ("fig5_flow.png", "fig6_slice.png", "fig7_fields.png", "fig8_running.png", "fig9_nu.png")]
    _fig_flow(plt, result, paths[0])
    _fig_slice(plt, result, paths[1], settings_filter or FilterSettings())
    _fig_fields(plt, result, paths[2])
    _fig_running(plt, result, paths[3])
    _fig_nu(plt, result, paths[4])
    log.info("figures written to %s", out)
    return paths
