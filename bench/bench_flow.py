"""Benchmark: palpate's Lucas-Kanade vs skimage.registration.optical_flow_ilk on the same pairs, robustly.

Pairs: Sintel alley_1 frames 2->3 (real ground truth, from ../shared/data or
$PALPATE_DATA) and a synthetic textured pair with a known smooth sub-pixel
flow.  The headline compares palpate's LK with ``sigma`` 4 (the window of
ilk's ``radius=7``, a 15x15 box of std 4.3 px) with ilk on the same pairs.

How it is timed.  The ratio used to vary from 49x to 183x between runs
(best of 10 calls of palpate's LK against best of 2 of ilk, timed seconds
apart, on a machine shared with other work): ilk's time is steady (a call
lasts seconds and averages the other processes' bursts out; CPU time
within +-5 % over rounds), palpate's is not (a 20-40 ms call falls inside
a burst or outside it: CPU time of the same call 15-38 ms at load 4-7, on
one thread too), so a best-of ratio is a lucky minimum of the load, not of
the method.  Now:

* both in this one process, after a warm-up call of every method that is
  not timed (first calls pay for imports, OpenCV's thread pool, palpate's
  per-thread buffers and their page faults; their cost is printed apart);
* in ``--rounds`` interleaved rounds (default 5): in each round ilk runs
  once per setting and every other method ``LK_REPEAT`` times (their
  median), right after one another, so that both see the same load; the
  ratio is taken per round and the median and range over rounds reported,
  with the spread of each method's own times (whose time varies);
* wall time with OpenCV on the thread budget (``palpate.threads``: all the
  cores unless ``PALPATE_THREADS`` says otherwise; skimage's ilk is
  single-threaded numpy/scipy) and CPU time of the process (all its
  threads: the work, the stabler figure on a loaded machine), and palpate's
  LK on one OpenCV thread, which is the like-for-like comparison with ilk.

``--stop-ab N`` instead times palpate's LK (sigma 4, one thread) with the
convergence tolerances of :data:`STOP_TOLERANCES`, call by call in turn
(the order reversed every other turn: a method timed in a block right
after another one measured 4-9 % slower than the same code timed before
it), N calls each, and prints the median CPU time of each, its ratio to
every warp of the cap, and the end-point error.

What is compared with what (ilk's settings against palpate's defaults):

* window: ilk ``radius=7``, a 15x15 box (std 4.32 px); palpate a Gaussian of
  std 4 (``sigma=4.0``), cut at 3 std;
* warps: ilk's default ``num_warp=10`` on every pyramid level (5 levels
  here: it halves down to 16 px); palpate 5 on the finest level and 2 on
  each of its 3 coarser ones (``iterations``, ``coarse_iterations``);
* median between warps: ilk's default ``prefilter=False`` has none (its
  ``prefilter=True`` is a 3x3 median before every warp); palpate a median
  before every warp;
* gradients: ilk central differences of the warped second frame, every
  warp; palpate Scharr of the first frame, once per level.

The headline ratio is against ilk's defaults (the function as users call
it); the closest-matching settings are timed in the same rounds and their
ratios printed beside: ``radius=7, num_warp=5, prefilter=True`` (palpate's
finest-level warp count and a median: half ilk's default work) and the same
with ``gaussian=True`` (a Gaussian window of std (2 radius + 1) / 4 = 3.75
px, the nearest to palpate's 4; on the synthetic pair its EPE is a little
lower than palpate's).  DIS (its presets ``lean``, palpate's default,
``medium`` and ``fast``) and Farneback (OpenCV) are printed for reference.

    .venv/bin/python bench/bench_flow.py [--rounds 5] [--pairs sintel,synthetic] [--stop-ab N]
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
from skimage.registration import optical_flow_ilk

from palpate.perception.flow import endpoint_error, get_backend
from palpate.threads import thread_budget

#: ilk's default settings (the headline) and the closest matches to palpate's layout (see the docstring)
ILK_DEFAULT = "skimage ilk r=7 (defaults)"
ILK_MATCHED = "skimage ilk r=7 num_warp=5 prefilter"
ILK_GAUSSIAN = "skimage ilk r=7 gaussian num_warp=5 pref."
LK_SIGMA4 = "palpate lk sigma 4"
LK_SIGMA4_ONE = "palpate lk sigma 4, 1 thread"
#: ``--stop-ab``: palpate's LK (sigma 4, one thread) with these convergence tolerances, px (0: every warp of the cap;
#: 0.01: the default; 0.05: a looser one, which stops levels that are still moving), called in turn
STOP_TOLERANCES = (0.0, 0.01, 0.05)
#: calls of each fast method per round, of which the median counts (a call takes 20-400 ms; a burst of another
#: process's work spoils one or two calls, not the median)
LK_REPEAT = 5
#: calls of each DIS preset per round (the same reason; their times are compared with one another)
DIS_REPEAT = 3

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


def _one_thread(fn: Callable[[], np.ndarray]) -> Callable[[], np.ndarray]:
    """``fn`` with OpenCV on one thread (like ilk; also how a pair runs when pairs are computed in parallel)."""

    def run() -> np.ndarray:
        threads = cv2.getNumThreads()
        cv2.setNumThreads(1)
        try:
            return fn()
        finally:
            cv2.setNumThreads(threads)

    return run


def _ilk(a: np.ndarray, b: np.ndarray, **settings: object) -> Callable[[], np.ndarray]:
    def run() -> np.ndarray:
        v, u = optical_flow_ilk(a, b, radius=7, **settings)
        return np.dstack([u, v])

    return run


def _methods(a: np.ndarray, b: np.ndarray) -> list[tuple[str, Callable[[], np.ndarray], int]]:
    """(label, call returning the flow, calls per round) of every method timed on the pair ``a``, ``b``."""
    lk, dis, farneback = get_backend("lk"), get_backend("dis"), get_backend("farneback")
    return [
        (ILK_DEFAULT, _ilk(a, b), 1),
        (ILK_MATCHED, _ilk(a, b, num_warp=5, prefilter=True), 1),
        (ILK_GAUSSIAN, _ilk(a, b, num_warp=5, prefilter=True, gaussian=True), 1),
        (LK_SIGMA4, lambda: lk(a, b, sigma=4.0)[0], LK_REPEAT),
        (LK_SIGMA4_ONE, _one_thread(lambda: lk(a, b, sigma=4.0)[0]), LK_REPEAT),
        ("palpate lk sigma 8 (default)", lambda: lk(a, b)[0], LK_REPEAT),
        ("opencv dis (lean: palpate's default)", lambda: dis(a, b)[0], DIS_REPEAT),
        ("opencv dis (medium)", lambda: dis(a, b, preset="medium")[0], DIS_REPEAT),
        ("opencv dis (fast)", lambda: dis(a, b, preset="fast")[0], DIS_REPEAT),
        ("opencv farneback", lambda: farneback(a, b)[0], 1),
    ]


def _timed(fn: Callable[[], np.ndarray]) -> tuple[float, float, np.ndarray]:
    """Wall and CPU seconds (all threads of the process) of one call, and its result."""
    c0, t0 = time.process_time(), time.perf_counter()
    out = fn()
    return time.perf_counter() - t0, time.process_time() - c0, out


def _spread(values: list[float], digits: int = 3) -> str:
    """``median [min-max]`` of ``values``."""
    return f"{statistics.median(values):.{digits}f} [{min(values):.{digits}f}-{max(values):.{digits}f}]"


def _bench_pair(name: str, a: np.ndarray, b: np.ndarray, truth: np.ndarray, mask: np.ndarray, rounds: int) -> str:
    """Time every method on one pair in interleaved rounds, print its table, return its headline."""
    methods = _methods(a, b)
    first, flows = {}, {}
    for label, fn, _ in methods:  # warm-up, not timed in the rounds
        first[label], _, flows[label] = _timed(fn)
    wall: dict[str, list[float]] = {label: [] for label, _, _ in methods}  # per round (median of its calls)
    cpu: dict[str, list[float]] = {label: [] for label, _, _ in methods}
    for _ in range(rounds):
        for label, fn, repeat in methods:
            calls = [_timed(fn) for _ in range(repeat)]
            wall[label].append(statistics.median(c[0] for c in calls))
            cpu[label].append(statistics.median(c[1] for c in calls))
    epe = {label: endpoint_error(flows[label], truth, mask) for label, _, _ in methods}
    print(f"\n{name}: {rounds} rounds; per method: median [min-max] over rounds (a round's value: median of its calls)")
    print(f"{'method':<42}{'first call s':>13}{'wall s':>22}{'cpu s':>22}{'EPE px':>8}"
          f"{'wall ratio to ilk':>24}{'cpu ratio to ilk':>24}")
    ratio_wall, ratio_cpu = {}, {}
    for label, _, _ in methods:
        ratio_wall[label] = [i / t for i, t in zip(wall[ILK_DEFAULT], wall[label])]
        ratio_cpu[label] = [i / t for i, t in zip(cpu[ILK_DEFAULT], cpu[label])]
        print(f"{label:<42}{first[label]:>13.3f}{_spread(wall[label]):>22}{_spread(cpu[label]):>22}{epe[label]:>8.4f}"
              f"{_spread(ratio_wall[label], 1):>24}{_spread(ratio_cpu[label], 1):>24}")
    one_thread_cpu = ratio_cpu[LK_SIGMA4_ONE]
    line = (f"{name}: palpate lk sigma 4 vs ilk defaults, per round over {rounds}: wall (OpenCV on "
            f"{cv2.getNumThreads()} threads) {_spread(ratio_wall[LK_SIGMA4], 0)}x, CPU on 1 OpenCV thread "
            f"{_spread(one_thread_cpu, 0)}x ({sum(r >= 100 for r in one_thread_cpu)} of {rounds} rounds >= 100x); "
            f"EPE {epe[LK_SIGMA4]:.4f} vs ilk {epe[ILK_DEFAULT]:.4f} px")
    for label in (ILK_MATCHED, ILK_GAUSSIAN):
        matched_wall = [m / t for m, t in zip(wall[label], wall[LK_SIGMA4])]
        matched_cpu = [m / t for m, t in zip(cpu[label], cpu[LK_SIGMA4_ONE])]
        line += (f"\n  vs {label.removeprefix('skimage ')} (EPE {epe[label]:.4f} px): wall "
                 f"{_spread(matched_wall, 0)}x, CPU 1 thread {_spread(matched_cpu, 0)}x")
    return line


def _stop_ab(name: str, a: np.ndarray, b: np.ndarray, truth: np.ndarray, mask: np.ndarray, calls: int) -> None:
    """Print palpate's LK with each of :data:`STOP_TOLERANCES`, timed call by call in turn (see the docstring)."""
    lk = get_backend("lk")
    runs = {tol: _one_thread(lambda tol=tol: lk(a, b, sigma=4.0, tolerance=tol)[0]) for tol in STOP_TOLERANCES}
    flows = {tol: run() for tol, run in runs.items()}  # warm-up, not timed
    cpu: dict[float, list[float]] = {tol: [] for tol in runs}
    for turn in range(calls):
        for tol in STOP_TOLERANCES if turn % 2 == 0 else STOP_TOLERANCES[::-1]:
            cpu[tol].append(_timed(runs[tol])[1])
    capped = statistics.median(cpu[0.0])
    print(f"\n{name}: palpate lk sigma 4, 1 OpenCV thread, {calls} calls of each in turn")
    for tol in STOP_TOLERANCES:
        median = statistics.median(cpu[tol])
        print(f"  tolerance {tol:<5g} px: CPU {median * 1e3:6.2f} ms, {capped / median:.3f}x every warp's speed; "
              f"EPE {endpoint_error(flows[tol], truth, mask):.5f} px")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds (ratios are per round)")
    parser.add_argument("--pairs", default="sintel,synthetic", help="pairs to run, comma-separated")
    parser.add_argument("--stop-ab", type=int, default=0, metavar="N",
                        help="instead: N calls each of palpate's LK with the convergence tolerances, in turn")
    args = parser.parse_args()
    budget = thread_budget()
    cv2.setNumThreads(budget)
    makers = {"sintel": _sintel, "synthetic": _synthetic}
    cases = [c for c in (makers[p.strip()]() for p in args.pairs.split(",")) if c is not None]
    print(f"load average {' '.join(f'{v:.2f}' for v in os.getloadavg())}; {os.cpu_count()} CPUs; thread budget "
          f"{budget}: OpenCV threads {cv2.getNumThreads()} (skimage's ilk: 1)")
    if args.stop_ab:
        for case in cases:
            _stop_ab(*case, calls=args.stop_ab)
        return
    headlines = [_bench_pair(*case, rounds=args.rounds) for case in cases]
    print(f"\nload average at the end {' '.join(f'{v:.2f}' for v in os.getloadavg())}")
    for line in headlines:
        print(line)


if __name__ == "__main__":
    main()
