"""Benchmark: palpate's Lucas-Kanade vs skimage.registration.optical_flow_ilk on the same pairs.

Pairs: Sintel alley_1 frames 2->3 (real ground truth, from ../shared/data or
$PALPATE_DATA) and a synthetic textured pair with a known smooth sub-pixel
flow.  Prints wall time, CPU time (all threads of the process: on a shared
machine the stabler measure of work; OpenCV uses several threads, skimage
one), the speed ratios and end-point error side by side (DIS and Farneback
for reference).  Best of ``repeat`` runs each.  The headline compares
palpate's LK with ``sigma`` 4 (the window of ilk's ``radius=7``, a 15x15 box
of std 4.3 px) with ilk on the same pairs in the same run; the default
``sigma`` 8 is printed beside it, and sigma 4 with OpenCV on one thread
(how a pair runs when ``estimate_flow`` already computes pairs in parallel;
beside the default it shows what OpenCV's thread sync costs).

What is compared with what (ilk's settings against palpate's defaults):

* window: ilk ``radius=7``, a 15x15 box (std 4.32 px); palpate a Gaussian of
  std 4 (``sigma=4.0``), cut at 3 std;
* warps: ilk's default ``num_warp=10`` on every pyramid level (5 levels
  here: it halves down to 16 px); palpate 5 on the finest level and 2 on
  each of its 3 coarser ones (``iterations``, ``coarse_iterations``);
* median between warps: ilk's default ``prefilter=False`` has none (its
  ``prefilter=True`` is a 3x3 median before every warp); palpate a 5x5
  median before every warp;
* gradients: ilk central differences of the warped second frame, every
  warp; palpate Scharr of the first frame, once per level.

The headline ratio is against ilk's defaults (the function as users call
it).  Two reference rows, one run each, show ilk nearer palpate's layout:
with its median (``prefilter=True``), and with palpate's finest-level warp
count too (``num_warp=5, prefilter=True``: ilk then does half its default
work); the headline prints the ratio against the latter as well.

    .venv/bin/python bench/bench_flow.py
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import cv2
import numpy as np
from skimage.registration import optical_flow_ilk

from palpate.perception.flow import endpoint_error, get_backend

#: reference rows: ilk with its median, and with palpate's finest-level warp count as well (see the docstring)
REFERENCE_MEDIAN = "ilk r=7 prefilter"
REFERENCE_MATCHED = "ilk r=7 num_warp=5 prefilter"
#: best of this many runs for palpate's rows and the OpenCV ones (a run takes 20-400 ms; on a shared machine one
#: burst of another process's work can slow all of five in a row); ilk's rows take seconds, best of 2 and of 1
LK_REPEAT = 10

DATA = Path(os.environ.get("PALPATE_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))


def _sintel():
    folder = DATA / "sintel_alley_1"
    if not folder.is_dir():
        return None
    a, b = (cv2.imread(str(folder / f"frame_000{i}.png"), cv2.IMREAD_GRAYSCALE).astype(np.float32) for i in (2, 3))
    raw = (folder / "flow_0002_0003.flo").read_bytes()
    w, h = np.frombuffer(raw[4:12], "<i4")
    truth = np.frombuffer(raw[12:], "<f4").reshape(h, w, 2)
    bad = (cv2.imread(str(folder / "invalid_0002.png"), 0) > 0) | (cv2.imread(str(folder / "occlusions_0002.png"), 0) > 0)
    return "sintel alley_1 1024x436", a, b, truth, np.all(np.abs(truth) < 1e9, axis=-1) & ~bad


def _synthetic():
    rng = np.random.default_rng(0)
    rows, cols = 480, 640
    tex = cv2.GaussianBlur(rng.standard_normal((rows + 64, cols + 64)).astype(np.float32), (0, 0), 2.0)
    tex = 128 + tex * (15 / tex.std())
    y, x = np.mgrid[0:rows, 0:cols].astype(np.float32)
    u = 1.5 * np.sin(2 * np.pi * y / rows) + 0.3
    v = 0.8 * np.cos(2 * np.pi * x / cols)
    a = tex[32:-32, 32:-32].copy()
    b = cv2.remap(tex, x + 32 - u, y + 32 - v, cv2.INTER_CUBIC)
    truth = np.dstack([u, v]).astype(np.float32)
    mask = np.zeros((rows, cols), bool)
    mask[16:-16, 16:-16] = True
    return "synthetic 640x480", a, b, truth, mask


def _time(fn, repeat=3):
    """Best wall and best CPU seconds of ``repeat`` calls, and the last result."""
    best, best_cpu, out = float("inf"), float("inf"), None
    for _ in range(repeat):
        c0, t0 = time.process_time(), time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
        best_cpu = min(best_cpu, time.process_time() - c0)
    return best, best_cpu, out


def _one_thread(fn):
    """``fn()`` with OpenCV on one thread (as a pair runs when pairs are computed in parallel)."""
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        return fn()
    finally:
        cv2.setNumThreads(threads)


def main() -> None:
    cases = [c for c in (_sintel(), _synthetic()) if c is not None]
    lk, dis, farneback = get_backend("lk"), get_backend("dis"), get_backend("farneback")
    print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}; {os.cpu_count()} CPUs, "
          f"OpenCV threads {cv2.getNumThreads()} (skimage: 1)")
    headline = []
    print(f"{'pair':<24}{'method':<32}{'wall s':>8}{'cpu s':>8}{'EPE px':>8}{'wall vs ilk':>12}{'cpu vs ilk':>11}")
    for name, a, b, truth, mask in cases:
        t_ilk, c_ilk, (vv, uu) = _time(lambda: optical_flow_ilk(a, b, radius=7), repeat=2)
        rows = [("skimage optical_flow_ilk r=7", t_ilk, c_ilk, np.dstack([uu, vv]))]
        for label, settings in ((REFERENCE_MEDIAN, {"prefilter": True}),
                                (REFERENCE_MATCHED, {"prefilter": True, "num_warp": 5})):
            t, c, (vv, uu) = _time(lambda: optical_flow_ilk(a, b, radius=7, **settings), repeat=1)
            rows.append((label, t, c, np.dstack([uu, vv])))
        for label, fn in (("palpate lk (sigma 8)", lambda: lk(a, b)[0]),
                          ("palpate lk (sigma 4)", lambda: lk(a, b, sigma=4.0)[0]),
                          ("palpate lk (sigma 4, 1 thread)", lambda: _one_thread(lambda: lk(a, b, sigma=4.0)[0])),
                          ("opencv dis (medium)", lambda: dis(a, b)[0]),
                          ("opencv farneback", lambda: farneback(a, b)[0])):
            rows.append((label, *_time(fn, repeat=LK_REPEAT)))
        epe = {}
        for label, t, c, flow in rows:
            epe[label] = endpoint_error(flow, truth, mask)
            print(f"{name:<24}{label:<32}{t:>8.3f}{c:>8.3f}{epe[label]:>8.3f}{t_ilk / t:>12.1f}{c_ilk / c:>11.1f}")
        ilk, matched, lk8, lk4, lk4one = rows[0], rows[2], rows[3], rows[4], rows[5]
        headline.append(f"{name}: palpate lk (sigma 4) {t_ilk / lk4[1]:.0f}x faster than ilk (wall; "
                        f"{c_ilk / lk4[2]:.0f}x CPU), EPE {epe[lk4[0]]:.4f} vs {epe[ilk[0]]:.4f} px; on 1 OpenCV "
                        f"thread {t_ilk / lk4one[1]:.0f}x (CPU {c_ilk / lk4one[2]:.0f}x); default sigma 8: "
                        f"{t_ilk / lk8[1]:.0f}x, EPE {epe[lk8[0]]:.4f} px; vs ilk num_warp=5 prefilter: "
                        f"{matched[1] / lk4[1]:.0f}x wall ({matched[2] / lk4[2]:.0f}x CPU), its EPE "
                        f"{epe[matched[0]]:.4f} px")
    print()
    for line in headline:
        print(line)


if __name__ == "__main__":
    main()
