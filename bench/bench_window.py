"""Per-window processing time of the probing loop against the window's own recording time.

One window of the soft foam F1 (4 cycles of 15 frames at 60 fps: 1 s of
recording) is recorded on the mock rig at each frame size, then processed
as the loop does: the achieved stimulus from the trace, and perception at
each gain of the ramp (G = 1, 4, 16).  The ratio processing / recording
below 1 means the loop keeps up with the camera (goal: less).  Each size
is measured with every flow backend given (default: the paper's LK and
OpenCV's DIS), side by side on the same recorded window, once with the
detection (the unfiltered frames' temporal spectrum) computed at every gain
and once computed for the first gain and reused (the loop's ``DetectionCache``).

Run: ``.venv/bin/python bench/bench_window.py [--sizes 128x96 320x240 640x480] [--flows lk dis] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import time

from palpate.perception.pipeline import DetectionCache
from palpate.policy.loop.contact import find_contact
from palpate.policy.loop.rig import build_rig, load_rig_config
from palpate.policy.loop.window import WindowRecorder, achieved_stimulus, analyze_window


def record_window(size: tuple[int, int], amplitude_mm: float):
    cfg = load_rig_config(overrides=["camera.synthetic.object=F1", f"camera.synthetic.scene.size=[{size[0]}, {size[1]}]"])
    rig = build_rig(cfg)
    guard = rig.actuator
    guard.connect()
    rig.camera.open()
    guard.enable()
    try:
        contact = find_contact(guard, rig.clock, cfg.probe.contact)
        guard.set_contact(contact.opening_mm)
        rec = WindowRecorder(guard, rig.camera, rig.clock, contact, cfg.probe.damage).record(0, amplitude_mm, cfg.probe.window)
    finally:
        rig.close()
    return cfg, rec


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["128x96", "320x240", "640x480"])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--gains", nargs="+", type=float, default=[1.0, 4.0, 16.0])
    parser.add_argument("--flows", nargs="+", default=["lk", "dis"])
    args = parser.parse_args()
    logging.getLogger("palpate.perception").setLevel(logging.ERROR)
    print(f"{'size':>9} {'flow':>5} {'reuse':>5} {'frames':>6} {'record s':>8} {'stimulus s':>10} "
          + " ".join(f"{'G=' + format(g, 'g') + ' s':>9}" for g in args.gains) + f" {'total s':>8} {'ratio':>6}")
    for text in args.sizes:
        w, h = (int(v) for v in text.split("x"))
        cfg, rec = record_window((w, h), 1.4)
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
    print(f"ratio = (stimulus estimate + perception at every gain) / recording time of the window; best of {args.repeat}")


if __name__ == "__main__":
    main()
