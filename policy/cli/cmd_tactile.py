"""``palpate tactile``: touch (seed 001) on real and simulated tactile arrays.

``palpate tactile icub [--data DIR]`` classifies the iCub grasp dataset
(10 objects, one sample per trial) with grouped cross-validation by trial
and prints the accuracy per class; ``palpate tactile hole-demo`` slides a
holed plate over a simulated 10x10 pad with a dead forcel and prints how
well the hole is located and tracked, with and without prediction;
``palpate tactile cooperative [--no-camera] [--no-touch]`` runs the probe
as cooperating schemas on the mock rig and prints what each schema did.
Exit codes of ``cooperative`` are the probe's (:class:`palpate.policy.loop.status.Status`);
it takes SIGINT, SIGTERM and SIGHUP as ``palpate probe`` does (once: end after
the schema under way and open; twice: stop now; exit code 130).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
from pathlib import Path

import numpy as np

from palpate.drivers import require_extra
from palpate.errors import UserError
from palpate.mocks.tactile_pad import PadConfig, SlidingPlateSource, TactilePad
from palpate.perception.classification import CrossValidationReport, TrainingSettings, cross_validate
from palpate.perception.tactile import HoleTracker, fit_calibration, grasp_feature_names, grasp_features
from palpate.jsonable import to_json
from palpate.policy.loop.rig import load_rig_config
from palpate.policy.cli.arguments import rig_file
from palpate.policy.cli.output import say
from palpate.policy.cli.simulated_rig import mock_resources
from palpate.policy.loop.schemas import run_program
from palpate.policy.loop.shutdown import StopRequest, graded_stop
from palpate.sensing.icub_grasp import GraspTrial, load_grasp_dataset

log = logging.getLogger(__name__)

#: ``$PALPATE_DATA/icub_grasp``, else ``shared/data/icub_grasp`` beside the project folder (``../shared`` from it)
DEFAULT_ICUB = (
    Path(os.environ.get("PALPATE_DATA", Path(__file__).resolve().parents[3] / "shared" / "data")) / "icub_grasp"
)
FEATURE_SETS = {"absolute": False, "relative": True}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="tactile_command", required=True, metavar="TASK")
    icub = sub.add_parser("icub", help="grouped cross-validated classification of the iCub grasp dataset")
    icub.add_argument("--data", type=Path, default=DEFAULT_ICUB, help="dataset folder (default: %(default)s)")
    icub.add_argument(
        "--features",
        choices=(*FEATURE_SETS, "both"),
        default="both",
        help="absolute (end posture + pressures), relative (change during the squeeze only), or both",
    )
    icub.add_argument("--classifier", choices=("logistic", "lda"), default="logistic")
    icub.add_argument("--json", action="store_true", help="print the reports as JSON")
    demo = sub.add_parser("hole-demo", help="locate and track a hole on a simulated 10x10 pad")
    demo.add_argument("--frames", type=int, default=40, help="frames of the slide (default: %(default)s)")
    demo.add_argument("--noise", type=float, default=30.0, help="read noise, counts (default: %(default)s)")
    demo.add_argument("--radius", type=float, default=2.0, help="hole radius, forcels (default: %(default)s)")
    demo.add_argument("--seed", type=int, default=3)
    demo.add_argument("--figure", type=Path, default=None, help="save a PNG of the track (like seed 001 Fig. 5)")
    coop = sub.add_parser("cooperative", help="the probe as cooperating schemas on the mock rig")
    coop.add_argument("--rig", default=None,
                      help="a shipped rig's name or a rig file with the mock gripper (default: the shipped mock rig)")
    coop.add_argument("--object", default=None, help="simulated object (default: the rig's)")
    coop.add_argument("--no-camera", action="store_true", help="a rig without cameras (touch only)")
    coop.add_argument("--no-touch", action="store_true", help="a rig without a tactile pad (vision and effort)")
    coop.add_argument("--json", action="store_true", help="print the events and the decision as JSON")


def trial_features(trials: list[GraspTrial], *, relative: bool) -> np.ndarray:
    """Feature matrix (n_trials, n_features) of :func:`grasp_features` (pressure = 255 - reading)."""
    return np.array([grasp_features(t.encoders, 255.0 - t.taxels, relative=relative) for t in trials])


def evaluate_icub(
    trials: list[GraspTrial], *, relative: bool, settings: TrainingSettings = TrainingSettings()
) -> CrossValidationReport:
    """Grouped (by trial) cross-validated classification of iCub grasp trials."""
    return cross_validate(
        trial_features(trials, relative=relative),
        [t.object_name for t in trials],
        [t.trial_id for t in trials],
        feature_names=grasp_feature_names(relative=relative),
        settings=settings,
    )


def _run_icub(args: argparse.Namespace) -> int:
    trials = load_grasp_dataset(args.data)
    settings = TrainingSettings(classifier=args.classifier)
    names = list(FEATURE_SETS) if args.features == "both" else [args.features]
    reports = {name: evaluate_icub(trials, relative=FEATURE_SETS[name], settings=settings) for name in names}
    if args.json:
        print(json.dumps({name: r.to_plain() for name, r in reports.items()}, indent=2))
        return 0
    classes = reports[names[0]].classes
    counts = {c: sum(t.object_name == c for t in trials) for c in classes}
    first = reports[names[0]]
    print(
        f"iCub grasp dataset: {len(trials)} trials of {len(classes)} objects; "
        f"{first.n_splits}-fold cross-validation grouped by trial; {args.classifier}; chance {100 / len(classes):.1f} %"
    )
    print(f"{'object':<22}{'trials':>7}" + "".join(f"{name:>12}" for name in names))
    for c in classes:
        print(f"{c:<22}{counts[c]:>7}" + "".join(f"{100 * reports[n].per_class_accuracy[c]:>11.1f}%" for n in names))
    print(f"{'all':<22}{len(trials):>7}" + "".join(f"{100 * reports[n].accuracy:>11.1f}%" for n in names))
    return 0


def _run_hole_demo(args: argparse.Namespace) -> int:
    if args.frames < 3:
        raise UserError(f"--frames must be >= 3, got {args.frames}")
    if args.noise < 0 or args.radius <= 0:
        raise UserError("--noise must be >= 0 and --radius > 0")
    pad = TactilePad(PadConfig(noise_sigma=args.noise, seed=args.seed))
    loads = np.linspace(0.0, 4.0, 9)
    calibration = fit_calibration(loads, pad.calibration_sweep(loads, repeats=8))
    bad = [tuple(int(v) for v in rc) for rc in np.argwhere(calibration.bad_mask)]
    s = np.linspace(0.0, 1.0, args.frames)
    truth = np.stack([2.8 + 4.0 * s, 2.8 + 3.5 * s + 0.3 * np.sin(3 * s)], axis=1)
    source = SlidingPlateSource(pad, truth, args.radius, load=2.0)
    source.open()
    images = [calibration.to_load(source.read().forces) for _ in range(args.frames)]
    source.close()
    tracks = {}
    for predict in (False, True):
        tracker = HoleTracker(args.radius, predict=predict, bad_mask=calibration.bad_mask)
        tracks[predict] = np.array([tracker.update(image).centre_xy for image in images])
    errors = {k: np.hypot(*(v - truth).T) for k, v in tracks.items()}
    print(f"simulated 10x10 pad, read noise {args.noise:g} counts, bad forcels found (row, col): {bad}")
    print(f"hole radius {args.radius:g} forcels, {args.frames} frames sliding "
          f"from {truth[0].round(2)} to {truth[-1].round(2)}")
    print(f"{'':<28}{'mean':>8}{'max':>8}  (error, forcels)")
    print(f"{'each frame on its own':<28}{errors[False].mean():>8.3f}{errors[False].max():>8.3f}")
    print(f"{'with prediction':<28}{errors[True].mean():>8.3f}{errors[True].max():>8.3f}")
    if args.figure is not None:
        _plot_track(args.figure, truth, tracks)
        print(f"figure: {args.figure}")
    return 0


def _plot_track(path: Path, truth: np.ndarray, tracks: dict[bool, np.ndarray]) -> None:
    matplotlib = require_extra("matplotlib", "figures", "--figure")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    ax.plot(*truth.T, "k-", label="true hole centre")
    ax.plot(*tracks[False].T, "x", color="tab:red", label="each frame on its own")
    ax.plot(*tracks[True].T, ".-", color="tab:blue", label="with prediction")
    ax.set_xlim(-0.5, 9.5)
    ax.set_ylim(9.5, -0.5)
    ax.set_xlabel("x (forcel column)")
    ax.set_ylabel("y (forcel row)")
    ax.set_aspect("equal")
    ax.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _run_cooperative(args: argparse.Namespace) -> int:
    overrides = [] if args.object is None else [f"camera.synthetic.object={args.object}"]
    cfg = load_rig_config(rig_file(args.rig, "--rig"), overrides)
    res = mock_resources(cfg, vision=not args.no_camera, touch=not args.no_touch)
    stop = StopRequest()
    with graded_stop(stop, exit_process=True):
        result = run_program(res, stop=stop)
    if args.json:
        events = [{"schema": e.schema, "state": e.state, "detail": e.detail, "t": e.t} for e in result.events]
        say(json.dumps(to_json({"status": result.status, "reason": result.reason, "events": events,
                                "decision": result.decision, "safe_state": result.safe_state}), indent=2))
    else:
        for e in result.events:
            say(f"{e.t:8.2f} s  {e.schema:<22}{e.state:<10}{e.detail}")
        say(f"status: {result.status}: {result.reason}")
        if result.decision is not None:
            d = result.decision
            say(f"decision: {'grasp' if d.graspable else 'do not grasp'} ({d.category}), "
                f"senses {', '.join(d.senses or ())}, force from {d.force_from}")
    return result.status.exit_code


def run(args: argparse.Namespace) -> int:
    if args.tactile_command == "icub":
        return _run_icub(args)
    if args.tactile_command == "cooperative":
        return _run_cooperative(args)
    return _run_hole_demo(args)
