"""Focus of expansion, time until adjacency and depth segmentation on an approaching camera."""

from __future__ import annotations

import logging

import numpy as np
import pytest

from palpate.mocks.approach_camera import render_approach
from palpate.perception.depth import (
    focus_of_expansion,
    segment_by_depth,
    time_until_adjacency,
    time_until_adjacency_map,
)
from palpate.perception.errors import InputError
from palpate.perception.flow import estimate_flow

log = logging.getLogger(__name__)


@pytest.fixture(scope="module")
def clip():
    return render_approach(n_frames=4)


def object_purity(labels: np.ndarray, truth_label: np.ndarray) -> list[tuple[int, float]]:
    """(majority segment, share of the object's labelled pixels in it) for each of the three objects."""
    out = []
    for obj in range(3):
        seg = labels[(truth_label == obj) & (labels >= 0)]
        counts = np.bincount(seg)
        out.append((int(np.argmax(counts)), float(counts.max() / counts.sum())))
    return out


def test_true_flow_gives_the_foe_and_the_depths_exactly(clip):
    width = clip.video.shape[2]
    for k in range(clip.flow.shape[0]):
        foe = focus_of_expansion(clip.flow[k])
        assert np.hypot(*(foe.foe_xy - clip.foe_xy)) < 1e-3 * width
        tau = time_until_adjacency_map(clip.flow[k], clip.foe_xy)
        finite = np.isfinite(tau)
        assert finite.mean() > 0.5
        np.testing.assert_allclose(tau[finite], clip.tau[k][finite], rtol=1e-4)
    seg = segment_by_depth(tau)
    purity = object_purity(seg.labels, clip.label[-2])
    assert len({s for s, _ in purity}) == 3 and min(p for _, p in purity) > 0.99


def test_foe_within_two_percent_of_the_width_with_estimated_flow(clip):
    field = estimate_flow(clip.video, method="dis")
    width = clip.video.shape[2]
    errors = [
        float(np.hypot(*(focus_of_expansion(field.flow[k], field.confidence[k]).foe_xy - clip.foe_xy)))
        for k in range(field.flow.shape[0])
    ]
    log.info("FOE error with DIS flow: %s px (2%% of the width = %.2f px)", np.round(errors, 2), 0.02 * width)
    assert max(errors) < 0.02 * width


def test_depth_segmentation_separates_the_three_objects(clip):
    field = estimate_flow(clip.video, method="farneback")
    for k in range(field.flow.shape[0]):
        foe = focus_of_expansion(field.flow[k], field.confidence[k])
        tau = time_until_adjacency_map(field.flow[k], foe.foe_xy)
        seg = segment_by_depth(tau)
        purity = object_purity(seg.labels, clip.label[k])
        true_tau = [float(np.median(clip.tau[k][clip.label[k] == obj])) for obj in range(3)]
        log.info(
            "pair %d: %d segments, peaks at tau %s (true objects %s), purity %s",
            k,
            seg.n_segments,
            np.round(seg.peaks_tau, 1),
            np.round(true_tau, 1),
            purity,
        )
        assert len({s for s, _ in purity}) == 3, purity
        assert min(p for _, p in purity) > 0.8, purity
        for (segment, _), expected in zip(purity, true_tau):
            assert seg.peaks_tau[segment] == pytest.approx(expected, rel=0.15)


def test_foe_survives_wrong_flow_lines(rng):
    foe_true = np.array([40.0, 30.0])
    pts = rng.uniform([0, 0], [128, 96], size=(400, 2))
    flow = 0.05 * (pts - foe_true)
    flow[:80] = rng.normal(0, 2.0, size=(80, 2))  # 20 % mismatches
    field = np.zeros((96, 128, 2))
    conf = np.zeros((96, 128))
    ij = np.round(pts).astype(int).clip([0, 0], [127, 95])
    field[ij[:, 1], ij[:, 0]] = flow
    conf[ij[:, 1], ij[:, 0]] = 1.0
    est = focus_of_expansion(field, conf, step=1, min_speed_px=0.1)
    plain = focus_of_expansion(field, conf, step=1, min_speed_px=0.1, robust_rounds=0)
    assert np.hypot(*(est.foe_xy - foe_true)) < 1.0
    assert np.hypot(*(est.foe_xy - foe_true)) < np.hypot(*(plain.foe_xy - foe_true))


def test_time_until_adjacency_undefined_for_receding_or_still_points():
    pts = np.array([[10.0, 0.0], [10.0, 0.0], [0.0, 0.0], [20.0, 0.0]])
    flow = np.array([[1.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [0.0, 0.0]])
    tau = time_until_adjacency(pts, flow, np.array([0.0, 0.0]))
    assert tau[0] == pytest.approx(11.0)  # r at the second frame / dr
    assert np.all(np.isnan(tau[1:]))


def test_segment_by_depth_finds_three_modes_and_rejects_too_few(rng):
    tau = np.concatenate([rng.lognormal(np.log(m), 0.05, 500) for m in (10.0, 20.0, 40.0)] + [[np.nan] * 5])
    seg = segment_by_depth(tau)
    assert seg.n_segments == 3
    np.testing.assert_allclose(seg.peaks_tau, [10, 20, 40], rtol=0.1)
    assert np.all(seg.labels[:500] == 0) and np.all(seg.labels[1000:1500] == 2)
    assert np.all(seg.labels[-5:] == -1)
    with pytest.raises(InputError, match="at least 10"):
        segment_by_depth(np.array([1.0, 2.0, np.nan]))
    with pytest.raises(InputError, match="faster than"):
        focus_of_expansion(np.zeros((10, 10, 2)))
