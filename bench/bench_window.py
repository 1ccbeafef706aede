"""Per-window processing time of the probing loop against the window's own recording time.

Two figures, both honest, for different questions:

- **the real loop** (``--loop-objects``, default F1 and C2): the probing
  loop (:func:`~palpate.policy.loop.probe.run_probe`) runs on the mock rig
  at each frame size, and every analysis it asks for is timed: the window's
  at each gain its ramp tries, and the still reference's at each gain not
  analysed before (``_null_energy``: once per gain per run, counted in the
  window that asked for it).  One line per window: the gains tried, the
  reference gains analysed, the seconds spent analysing (achieved stimulus
  included) and that over the window's recording time (goal: below 1), and
  the CPU seconds of those that were the reference's.  ``--reference full``
  analyses the reference in full (statistics of nu, p and a) instead of the
  loop's E-and-SNR-only analysis (``energy_only``): both in one run compare
  the two (the same E, so the same ramp and windows).  The loop reads the
  reference's E lazily (only at the gains whose ramp decision turns on it);
  ``--null-energy eager lazy`` also runs it with the reference read at every
  gain tried (the loop before it was lazy), in the same process: the same
  decisions, the cost of the analyses laziness leaves out.  The loop runs
  with freed memory kept in the process, as the ``palpate`` command keeps it
  (:func:`palpate.heap.keep_freed_memory`); ``--heap kept default`` also
  runs it with glibc's defaults (freed arrays handed back to the kernel and
  faulted in again), interleaved per object.
- **the fixed sweep** (``--gains``, default G = 1, 4, 16): one window of the
  soft foam F1 (4 cycles of 15 frames at 60 fps: 1 s of recording) is
  recorded on the mock rig and analysed at every gain given, once without
  and once with the per-window cache the loop passes
  (:class:`~palpate.perception.pipeline.DetectionCache`: the detection, the
  matched filter's G-independent parts, the structure metric); the ratio is
  the time for all those gains over the recording time, i.e. a window whose
  ramp tries every gain, without the reference's analyses.

``--reference-cost``: the still reference of each loop object is recorded
at each size and analysed at every gain of ``--gains`` with one cache for
the run (as the loop's ``reference_detection``), in full and E-and-SNR only,
best CPU s of ``--repeat`` and the stages of the last.

Each size is measured with every flow backend given (default: the paper's
LK and OpenCV's DIS).  The machine may be shared: compare figures of one run.

Run: ``.venv/bin/python bench/bench_window.py [--sizes 128x96 320x240 640x480] [--flows lk dis] [--repeat 3]
[--loop-objects F1 C2] [--reference energy full] [--null-energy eager lazy] [--heap kept default]``
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import logging
import time
from collections.abc import Callable
from typing import Any

from palpate.heap import kept_heap
from palpate.perception.pipeline import DetectionCache
from palpate.policy.loop import probe as probe_module
from palpate.policy.loop.contact import find_contact
from palpate.policy.loop.probe import run_probe
from palpate.policy.loop.rig import build_rig, load_rig_config
from palpate.policy.loop.window import WindowRecorder, achieved_stimulus, analyze_window


def record_window(size: tuple[int, int], amplitude_mm: float, obj: str = "F1", index: int = 0):
    cfg = load_rig_config(overrides=[f"camera.synthetic.object={obj}", f"camera.synthetic.scene.size=[{size[0]}, {size[1]}]"])
    rig = build_rig(cfg)
    guard = rig.actuator
    guard.connect()
    rig.camera.open()
    guard.enable()
    try:
        contact = find_contact(guard, rig.clock, cfg.probe.contact)
        guard.set_contact(contact.opening_mm)
        rec = WindowRecorder(guard, rig.camera, rig.clock, contact, cfg.probe.damage).record(index, amplitude_mm,
                                                                                             cfg.probe.window)
    finally:
        rig.close()
    return cfg, rec


@dataclasses.dataclass
class _WindowCost:
    """What the loop spent analysing one window: its gains, the reference's gains, seconds, recording s."""

    index: int
    recording_s: float
    gains: list[float] = dataclasses.field(default_factory=list)
    reference_gains: list[float] = dataclasses.field(default_factory=list)
    seconds: float = 0.0
    cpu_seconds: float = 0.0
    reference_cpu_seconds: float = 0.0


def _timed(function: Callable[..., Any], spent: Callable[[Any, float, float, float | None], None]) -> Callable[..., Any]:
    """``function`` with its wall and CPU time handed to ``spent(recording, seconds, cpu_seconds, gain)``."""

    def timed(rec, *args, **kwargs):
        t0, c0 = time.perf_counter(), time.process_time()
        out = function(rec, *args, **kwargs)
        spent(rec, time.perf_counter() - t0, time.process_time() - c0, args[0] if args else None)
        return out

    return timed


def _in_full(function: Callable[..., Any]) -> Callable[..., Any]:
    """``function`` (``analyze_window``) with ``energy_only`` dropped: the reference analysed in full."""

    def full(rec, *args, **kwargs):
        kwargs.pop("energy_only", None)
        return function(rec, *args, **kwargs)

    return full


def _eager(function: Callable[..., Any]) -> Callable[..., Any]:
    """``function`` (``observation``) with the still reference's E read at once, needed or not (the eager loop)."""

    def eager(rec, analysis, null_energy=0.0):
        return function(rec, analysis, null_energy() if callable(null_energy) else null_energy)

    return eager


def loop_costs(size: tuple[int, int], obj: str, flow: str, reference: str = "energy",
               null_energy: str = "lazy") -> tuple[list[_WindowCost], str]:
    """Run the probing loop on the mock rig filming ``obj`` at ``size``; each window's analysis cost, and the status.

    ``reference``: ``energy`` (the loop's E-and-SNR-only analysis of the still reference) or ``full``.
    ``null_energy``: ``lazy`` (the loop's: the reference analysed only where the ramp needs it) or ``eager``
    (at every gain tried).
    """
    cfg = load_rig_config(overrides=[f"camera.synthetic.object={obj}", f"camera.synthetic.scene.size=[{size[0]}, {size[1]}]",
                                     f"analysis.flow={flow}"])
    windows: list[_WindowCost] = []

    def spent(rec, seconds: float, cpu_seconds: float, gain: float | None) -> None:
        if rec.index >= 0 and (not windows or windows[-1].index != rec.index):
            windows.append(_WindowCost(rec.index, rec.cycles * rec.period_s))
        if not windows:  # nothing is analysed before the first window; keep it anyway
            windows.append(_WindowCost(rec.index, rec.cycles * rec.period_s))
        cost = windows[-1]
        cost.seconds += seconds
        cost.cpu_seconds += cpu_seconds
        if rec.index < 0:
            cost.reference_cpu_seconds += cpu_seconds
        if gain is not None:
            (cost.gains if rec.index >= 0 else cost.reference_gains).append(float(gain))

    originals = probe_module.analyze_window, probe_module.achieved_stimulus, probe_module.observation
    probe_module.analyze_window = _timed(originals[0] if reference == "energy" else _in_full(originals[0]), spent)
    probe_module.achieved_stimulus = _timed(originals[1], spent)
    if null_energy == "eager":
        probe_module.observation = _eager(originals[2])
    try:
        result = run_probe(build_rig(cfg))
    finally:
        probe_module.analyze_window, probe_module.achieved_stimulus, probe_module.observation = originals
    return windows, result.status.value


def sweep(args: argparse.Namespace, text: str, size: tuple[int, int]) -> None:
    """The fixed sweep: one recorded window analysed at every gain of ``args.gains``, without and with the cache."""
    cfg, rec = record_window(size, 1.4)
    recording_s = rec.cycles * rec.period_s
    for flow, reuse in ((f, r) for f in args.flows for r in (False, True)):
        settings = dataclasses.replace(cfg.analysis, flow=flow)
        best_stim, best = float("inf"), {g: float("inf") for g in args.gains}
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            achieved = achieved_stimulus(rec)
            best_stim = min(best_stim, time.perf_counter() - t0)
            cache = DetectionCache() if reuse else None
            for g in args.gains:
                t0 = time.perf_counter()
                analyze_window(rec, g, settings, achieved=achieved, detection_cache=cache)
                best[g] = min(best[g], time.perf_counter() - t0)
        total = best_stim + sum(best.values())
        print(f"{text:>9} {flow:>5} {'yes' if reuse else 'no':>5} {len(rec.frames):>6} {recording_s:>8.2f} {best_stim:>10.3f} "
              + " ".join(f"{best[g]:>9.3f}" for g in args.gains) + f" {total:>8.3f} {total / recording_s:>6.2f}",
              flush=True)


def reference_cost(args: argparse.Namespace, text: str, size: tuple[int, int], obj: str, flow: str) -> None:
    """The still reference of ``obj`` analysed at every gain, in full and E-and-SNR only: CPU s and stages."""
    cfg, rec = record_window(size, 0.0, obj, index=-1)
    settings = dataclasses.replace(cfg.analysis, flow=flow)
    cache = DetectionCache()
    analyze_window(rec, args.gains[0], settings, detection_cache=cache, energy_only=True)  # the run's first: detection
    first = {key: round(v, 2) for key, v in cache_first_timings(rec, args.gains[0], settings).items()}
    print(f"{text:>9} {flow:>5} {obj:>6} first analysis's stages without a cache (s): {first}", flush=True)
    for gain in args.gains:
        best: dict[bool, float] = {}
        for energy_only in (False, True):
            for _ in range(args.repeat):
                c0 = time.process_time()
                result = analyze_window(rec, gain, settings, detection_cache=cache, energy_only=energy_only).result
                best[energy_only] = min(best.get(energy_only, float("inf")), time.process_time() - c0)
            stages = {key: round(v, 2) for key, v in result.timings.items()}
            print(f"{text:>9} {flow:>5} {obj:>6} G={gain:<4g} {'energy' if energy_only else 'full':>6} "
                  f"{best[energy_only]:>7.2f} cpu s  E={result.energy:.4g} SNR={result.snr:.4g}  stages {stages}",
                  flush=True)


def cache_first_timings(rec: Any, gain: float, settings: Any) -> dict[str, float]:
    """The stages of one analysis of ``rec`` with a fresh cache (what the run's first reference analysis costs)."""
    return analyze_window(rec, gain, settings, detection_cache=DetectionCache(), energy_only=True).result.timings


def _gains(values: list[float]) -> str:
    return ",".join(format(g, "g") for g in values) or "-"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["128x96", "320x240", "640x480"])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--gains", nargs="+", type=float, default=[1.0, 4.0, 16.0])
    parser.add_argument("--flows", nargs="+", default=["lk", "dis"])
    parser.add_argument("--loop-objects", nargs="*", default=["F1", "C2"],
                        help="catalogue objects the real loop probes at each size (none: skip the loop)")
    parser.add_argument("--no-sweep", action="store_true", help="only the real loop's figures")
    parser.add_argument("--reference-cost", action="store_true",
                        help="the still reference of each loop object analysed at --gains, in full and E and SNR only")
    parser.add_argument("--reference", nargs="+", choices=["energy", "full"], default=["energy"],
                        help="the still reference's analysis in the loop: E and SNR only (the loop's) or in full")
    parser.add_argument("--null-energy", nargs="+", choices=["lazy", "eager"], default=["lazy"],
                        help="when the loop reads the still reference's E: only where the ramp needs it (the loop's) "
                             "or at every gain tried; several: interleaved per object, in one process")
    parser.add_argument("--heap", nargs="+", choices=["kept", "default"], default=["kept"],
                        help="freed memory kept in the process (the palpate command's) or glibc's defaults; "
                             "several: interleaved per object, in one process")
    args = parser.parse_args()
    logging.getLogger("palpate").setLevel(logging.ERROR)
    sizes = [(text, tuple(int(v) for v in text.split("x"))) for text in args.sizes]
    if args.reference_cost:
        for (text, size), flow, obj in ((s, f, o) for s in sizes for f in args.flows for o in args.loop_objects):
            reference_cost(args, text, size, obj, flow)
        return
    if args.loop_objects:
        print("the real loop (run_probe on the mock rig): per window, the gains its ramp tried, the still reference's "
              "gains analysed for it, analysis seconds / recording seconds (cpu s: all threads of the process)")
        print(f"{'size':>9} {'flow':>5} {'object':>6} {'ref':>18} {'window':>6} {'gains':>10} {'ref gains':>10} "
              f"{'record s':>8} {'analysis s':>10} {'cpu s':>7} {'ref cpu s':>9} {'ratio':>6}")
        for (text, size), flow, obj, kind, when, heap in (
                (s, f, o, m, n, h) for s in sizes for f in args.flows for o in args.loop_objects
                for m in args.reference for n in args.null_energy for h in args.heap):
            with kept_heap() if heap == "kept" else contextlib.nullcontext():
                windows, status = loop_costs(size, obj, flow, kind, when)
            mode = f"{kind}/{when}/{heap}"
            for w in windows:
                print(f"{text:>9} {flow:>5} {obj:>6} {mode:>18} {w.index:>6} {_gains(w.gains):>10} "
                      f"{_gains(w.reference_gains):>10} {w.recording_s:>8.2f} {w.seconds:>10.3f} {w.cpu_seconds:>7.2f} "
                      f"{w.reference_cpu_seconds:>9.2f} {w.seconds / w.recording_s:>6.2f}", flush=True)
            later = [w.seconds / w.recording_s for w in windows[1:]]
            print(f"{text:>9} {flow:>5} {obj:>6} {mode:>18} status {status}; window 0 {windows[0].seconds / windows[0].recording_s:.2f}x"
                  + (f", later windows {min(later):.2f}-{max(later):.2f}x" if later else "")
                  if windows else f"{text:>9} {flow:>5} {obj:>6} {mode:>18} status {status}; no window analysed", flush=True)
    if not args.no_sweep:
        print("the fixed sweep: one window of F1 analysed at every gain given (no reference analyses)")
        print(f"{'size':>9} {'flow':>5} {'reuse':>5} {'frames':>6} {'record s':>8} {'stimulus s':>10} "
              + " ".join(f"{'G=' + format(g, 'g') + ' s':>9}" for g in args.gains) + f" {'total s':>8} {'ratio':>6}")
        for text, size in sizes:
            sweep(args, text, size)
        print(f"ratio = (stimulus estimate + perception at every gain) / recording time of the window; best of {args.repeat}")


if __name__ == "__main__":
    main()
