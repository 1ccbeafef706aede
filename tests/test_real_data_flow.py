"""Real data: Sintel alley_1 end-point error per backend; breathing in the EVM baby video."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from palpate.perception.flow import endpoint_error, estimate_flow
from palpate.perception.pipeline import AnalysisSettings, analyze_video
from palpate.sensing.video_file import read_video

BREATHING_HZ = 0.55  # the baby's breathing (inside the published 0.4-3 Hz band; peak of the chest flow spectrum)
UNRELATED_HZ = 2.3


def read_flo(path) -> np.ndarray:
    """Middlebury .flo: 'PIEH', int32 width, height, then (u, v) float32 pairs row by row."""
    raw = path.read_bytes()
    assert raw[:4] == b"PIEH", f"{path}: not a .flo file"
    width, height = np.frombuffer(raw[4:12], "<i4")
    return np.frombuffer(raw[12:], "<f4").reshape(height, width, 2)


@pytest.fixture(scope="module")
def sintel(shared_data):
    folder = shared_data / "sintel_alley_1"
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    frames = [cv2.imread(str(folder / f"frame_000{i}.png"), cv2.IMREAD_GRAYSCALE).astype(np.float32) for i in (2, 3)]
    truth = read_flo(folder / "flow_0002_0003.flo")
    invalid = cv2.imread(str(folder / "invalid_0002.png"), cv2.IMREAD_GRAYSCALE) > 0
    occluded = cv2.imread(str(folder / "occlusions_0002.png"), cv2.IMREAD_GRAYSCALE) > 0
    known = np.all(np.abs(truth) < 1e9, axis=-1)
    return np.stack(frames), truth, known & ~invalid & ~occluded


@pytest.mark.parametrize(("method", "limit"), [("lk", 1.5), ("dis", 1.5), ("farneback", 2.0)])
def test_sintel_endpoint_error(sintel, method, limit):
    video, truth, mask = sintel
    field = estimate_flow(video, method)
    epe = endpoint_error(field.flow[0], truth, mask)
    zero = endpoint_error(np.zeros_like(truth), truth, mask)
    assert epe <= limit, f"{method}: EPE {epe:.3f} px (zero flow: {zero:.3f} px)"
    assert epe < 0.4 * zero  # far better than no motion at all


def test_baby_breathing_rate_has_clearly_higher_snr(shared_data):
    path = shared_data / "evm" / "baby.mp4"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    video, fps = read_video(path, scale=0.25)
    assert fps == pytest.approx(30.0)
    breathing = analyze_video(video, fps / BREATHING_HZ, AnalysisSettings())
    unrelated = analyze_video(video, fps / UNRELATED_HZ, AnalysisSettings())
    assert breathing.periodic and not unrelated.periodic
    assert breathing.detection_snr > 10 * unrelated.detection_snr
    assert breathing.snr > 2 * unrelated.snr
    # the periodic region is on the baby's chest, not the whole frame
    x, y, w, h = breathing.roi
    assert w * h < 0.3 * video.shape[1] * video.shape[2]


def test_the_vibrating_guitar_string_is_periodic_on_the_paper_path(shared_data):
    """600 fps guitar clip: the A string (110 Hz) is periodic with the flow estimator; 97 Hz is not."""
    path = shared_data / "evm" / "guitar1sec.mp4"
    if not path.is_file():
        pytest.skip(f"{path} is absent")
    video, _ = read_video(path)
    string = analyze_video(video, 600.0 / 110.0, AnalysisSettings())
    assert string.periodic
    x, y, w, h = string.roi
    assert w > 2 * h and w * h < 0.3 * video.shape[1] * video.shape[2]  # along the string, a small part
    assert not analyze_video(video, 600.0 / 97.0, AnalysisSettings()).periodic
