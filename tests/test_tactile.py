"""Tactile arrays: source contract, calibration, bad forcels, hole finder, tracking (seed 001)."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from palpate.mocks.tactile_pad import (
    PadConfig,
    SlidingPlateSource,
    TactilePad,
    render_cylinder,
    render_plate_with_hole,
)
from palpate.perception.errors import InputError
from palpate.perception.tactile import (
    HoleTracker,
    fill_bad_forcels,
    find_bad_forcels,
    find_hole,
    fit_calibration,
)
from palpate.sensing.errors import SourceError
from palpate.sensing.tactile import RecordedTactileSource, TactileSource

CAL_LOADS = np.linspace(0.0, 4.0, 9)
HOLE_RADIUS = 2.0


def calibrated_pad(noise_sigma: float, seed: int = 3, **kw):
    pad = TactilePad(PadConfig(noise_sigma=noise_sigma, seed=seed, **kw))
    return pad, fit_calibration(CAL_LOADS, pad.calibration_sweep(CAL_LOADS, repeats=8))


def test_recorded_source_replays_frames_with_times():
    forces = np.arange(2 * 3 * 4, dtype=np.float32).reshape(2, 3, 4)
    src = RecordedTactileSource(forces, times=[0.5, 0.6])
    assert isinstance(src, TactileSource)
    assert src.shape == (3, 4)
    with pytest.raises(SourceError, match="before open"):
        src.read()
    src.open()
    first, second = src.read(), src.read()
    assert (first.index, first.t, second.t) == (0, 0.5, 0.6)
    np.testing.assert_array_equal(second.forces, forces[1])
    assert second.forces.dtype == np.float32
    with pytest.raises(SourceError, match="exhausted after 2"):
        src.read()


@pytest.mark.parametrize(
    ("forces", "times", "match"),
    [
        (np.zeros((3, 4)), None, r"\(n, rows, cols\)"),
        (np.full((2, 3, 3), np.nan), None, "non-finite"),
        (np.zeros((2, 3, 3)), [0.0, 0.0], "increase strictly"),
    ],
)
def test_recorded_source_rejects_bad_recordings(forces, times, match):
    with pytest.raises(ValueError, match=match):
        RecordedTactileSource(forces, times)


def test_pad_response_is_monotone_nonlinear_and_dead_forcel_reads_zero():
    pad = TactilePad(PadConfig(noise_sigma=0.0))
    sweep = pad.calibration_sweep(CAL_LOADS)
    healthy = np.delete(sweep.reshape(len(CAL_LOADS), -1), 9, axis=1)  # forcel (0, 9) is dead
    steps = np.diff(healthy, axis=0)
    assert np.all(steps > 0)
    assert np.all(steps[-1] < 0.6 * steps[0])  # saturating, not linear
    assert np.all(sweep[:, 0, 9] == 0)


def test_calibration_recovers_loads_between_the_calibration_points():
    pad, cal = calibrated_pad(noise_sigma=2.0)
    for load in (0.25, 1.3, 2.1, 3.4):
        est = cal.to_load(pad.read(np.full(pad.shape, load)), fill_bad=False)
        err = np.abs(est[~cal.bad_mask] - load)
        assert np.max(err) < 0.05 * CAL_LOADS[-1], (load, np.max(err))
        assert np.isnan(est[0, 9])
    # a graded load image (the cylinder) is recovered forcel by forcel
    truth = render_cylinder(pad.shape, (4.5, 4.5), np.deg2rad(35), 1.8, 3.0)
    est = cal.to_load(pad.read(truth))
    good = ~cal.bad_mask
    assert np.max(np.abs(est[good] - truth[good])) < 0.2


def test_dead_and_stuck_forcels_are_found():
    pad = TactilePad(PadConfig(dead=((0, 9),), stuck=(((6, 2), 400.0),), noise_sigma=3.0))
    sweep = pad.calibration_sweep(CAL_LOADS)
    mask = find_bad_forcels(sweep)
    assert {tuple(int(v) for v in rc) for rc in np.argwhere(mask)} == {(0, 9), (6, 2)}
    # from a live recording too: a plate sliding onto the pad (every forcel pressed at some time)
    traj = np.stack([np.linspace(-12, 4.5, 20), np.linspace(-11, 5.0, 20)], axis=1)
    src = SlidingPlateSource(pad, traj, hole_radius=2.0)
    src.open()
    live = np.array([src.read().forces for _ in range(len(traj))])
    assert {tuple(int(v) for v in rc) for rc in np.argwhere(find_bad_forcels(live))} == {(0, 9), (6, 2)}


def test_fill_bad_forcels_uses_valid_neighbours_only():
    image = np.arange(16, dtype=float).reshape(4, 4)
    mask = np.zeros((4, 4), bool)
    mask[0, 0] = mask[0, 1] = True
    out = fill_bad_forcels(image, mask)
    assert out[0, 1] == pytest.approx((image[0, 2] + image[1, 1]) / 2)
    assert out[0, 0] == pytest.approx(image[1, 0])  # its only valid neighbour in the first pass
    with pytest.raises(InputError, match="every forcel"):
        fill_bad_forcels(image, np.ones((4, 4), bool))


def test_hole_centre_within_half_a_forcel_with_a_dead_forcel(rng):
    pad, cal = calibrated_pad(noise_sigma=8.0)
    assert cal.bad_mask[0, 9] and cal.bad_mask.sum() == 1
    errors = []
    for _ in range(25):
        truth = rng.uniform(2.5, 6.5, size=2)
        raw = pad.read(render_plate_with_hole(pad.shape, truth, HOLE_RADIUS, 2.0))
        est = find_hole(cal.to_load(raw), HOLE_RADIUS, bad_mask=cal.bad_mask)
        assert est.found
        errors.append(float(np.hypot(*(est.centre_xy - truth))))
    logging.getLogger(__name__).info("hole error: mean %.3f max %.3f forcels", np.mean(errors), np.max(errors))
    assert max(errors) < 0.5


def test_unmasked_dead_forcel_biases_the_estimate_near_it():
    """The seed's remark: a dead forcel next to the hole joins it unless it is masked."""
    pad, cal = calibrated_pad(noise_sigma=2.0, dead=((3, 5),))
    truth = np.array([4.3, 5.6])
    raw = pad.read(render_plate_with_hole(pad.shape, truth, HOLE_RADIUS, 2.0))
    loads = cal.to_load(raw, fill_bad=False)
    loads[3, 5] = 0.0  # what the dead forcel reports when not masked
    masked = np.hypot(*(find_hole(loads, HOLE_RADIUS, bad_mask=cal.bad_mask).centre_xy - truth))
    unmasked = np.hypot(*(find_hole(loads, HOLE_RADIUS).centre_xy - truth))
    assert masked < 0.1
    assert unmasked > 2 * masked


def test_no_hole_in_a_uniform_press_or_a_cylinder():
    pad, cal = calibrated_pad(noise_sigma=2.0)
    flat = cal.to_load(pad.read(np.full(pad.shape, 2.0)))
    holed = cal.to_load(pad.read(render_plate_with_hole(pad.shape, (4.5, 4.5), HOLE_RADIUS, 2.0)))
    assert find_hole(flat, HOLE_RADIUS, bad_mask=cal.bad_mask).confidence < 0.5 * find_hole(
        holed, HOLE_RADIUS, bad_mask=cal.bad_mask
    ).confidence


def sliding_errors(noise_sigma: float, seed: int) -> dict[bool, float]:
    pad, cal = calibrated_pad(noise_sigma=noise_sigma, seed=seed)
    s = np.linspace(0.0, 1.0, 40)
    truth = np.stack([2.8 + 4.0 * s, 2.8 + 3.5 * s + 0.3 * np.sin(3 * s)], axis=1)
    src = SlidingPlateSource(pad, truth, HOLE_RADIUS, load=2.0)
    src.open()
    images = [cal.to_load(src.read().forces) for _ in range(len(truth))]
    out = {}
    for predict in (False, True):
        tracker = HoleTracker(HOLE_RADIUS, predict=predict, bad_mask=cal.bad_mask)
        est = np.array([tracker.update(im).centre_xy for im in images])
        out[predict] = float(np.mean(np.hypot(*(est - truth).T)))
    return out


@pytest.mark.parametrize(("noise_sigma", "seed"), [(20.0, 3), (40.0, 4), (60.0, 5)])
def test_tracking_error_smaller_with_prediction(noise_sigma, seed):
    errors = sliding_errors(noise_sigma, seed)
    logging.getLogger(__name__).info(
        "noise %.0f: mean tracking error without %.3f, with prediction %.3f forcels",
        noise_sigma,
        errors[False],
        errors[True],
    )
    assert errors[True] < 0.8 * errors[False]
