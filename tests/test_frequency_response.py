"""Frequency response: the lock-in's complex stiffness, the drive corrections, the visible strain's lag.

Truth: known complex amplitudes for synthetic signals; ObjectSpec.complex_stiffness for the
viscoelastic objects squeezed on the mock rig; the levels given to the independent squeeze videos
(mocks/photo_squeeze) for the visible strain.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from palpate.actuators.stimulus import SqueezeWaveform, StimulusStreamer
from palpate.mocks.photo_squeeze import make_squeeze_clip
from palpate.perception.errors import InputError
from palpate.perception.frequency_response import (
    FrequencyPoint,
    FrequencyResponse,
    lockin_amplitude,
    mechanical_point,
    remove_series_compliance,
    subtract_free_air,
    visual_strain_ratio,
)
from palpate.policy.loop.contact import move_to
from palpate.policy.loop.rig import build_rig, load_rig_config

K_TRUE = 2.0 + 0.8j  # N/mm


def synthetic(seed: int, *, noise: float = 0.01, frequency_hz: float = 1.0, span_s: float = 5.3,
              drift: float = 0.0, n: int = 500) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Irregular sample times; compression 1 + 0.5 cos; effort K_TRUE times it plus noise (and a drift)."""
    rng = np.random.default_rng(seed)
    t = np.sort(rng.uniform(0.0, span_s, n))
    w = 2 * math.pi * frequency_hz
    x = 1.0 + 0.5 * np.cos(w * t + 0.4)
    y = 3.0 + np.real(K_TRUE * 0.5 * np.exp(1j * (w * t + 0.4))) + drift * t + rng.normal(0.0, noise, n)
    return t, x, y


def test_lockin_recovers_a_known_stiffness_on_irregular_samples() -> None:
    p = mechanical_point(*synthetic(0), 1.0, "N")
    assert p.stiffness == pytest.approx(K_TRUE, abs=0.01)
    assert p.storage == pytest.approx(2.0, abs=0.01) and p.loss == pytest.approx(0.8, abs=0.01)
    assert p.loss_tangent == pytest.approx(0.4, abs=0.005)
    assert p.damping == pytest.approx(0.8 / (2 * math.pi), abs=0.002)
    assert p.effort_unit == "N" and p.strain_ratio is None and p.strain_lag_rad is None


def test_a_slow_drift_of_the_effort_does_not_leak_into_the_loss() -> None:
    p = mechanical_point(*synthetic(1, drift=0.3), 1.0, "N")  # 0.3 N/s: 1.6 N over the record, 4x the swing
    assert p.stiffness == pytest.approx(K_TRUE, abs=0.01)


def test_stated_uncertainties_match_the_scatter() -> None:
    points = [mechanical_point(*synthetic(seed, noise=0.05), 1.0, "N") for seed in range(150)]
    magnitude = np.array([abs(p.stiffness) for p in points])
    tangent = np.array([p.loss_tangent for p in points])
    stated_mag = np.median([p.stiffness_std for p in points])
    stated_tan = np.median([p.loss_tangent_std for p in points])
    assert np.std(magnitude) == pytest.approx(stated_mag, rel=0.25)
    assert np.std(tangent) == pytest.approx(stated_tan, rel=0.25)
    assert abs(np.mean(tangent) - 0.4) < 3 * stated_tan / math.sqrt(len(points))  # unbiased


@pytest.mark.parametrize(("args", "words"), [
    ((np.arange(5.0), np.ones(5), np.ones(5)), "only 5 finite samples"),
    ((np.linspace(0, 1.5, 200), None, None), "needs >= 2 whole cycles"),
    ((np.linspace(0, 5, 200), np.ones(200), None), "no compression at that frequency"),
    ((np.linspace(0, 5, 200), np.ones(199), None), "one length"),
    ((np.linspace(0, 5, 8), None, None), "need >= 4 per cycle"),
])
def test_bad_input_is_one_clear_line(args, words: str) -> None:
    t = args[0]
    x = 1 + 0.5 * np.cos(2 * math.pi * t) if args[1] is None else args[1]
    y = 2 * np.asarray(x, float) if args[2] is None else args[2]
    with pytest.raises(ValueError, match=words) as info:
        mechanical_point(t, x, y if len(y) == len(x) else y[: len(x)], 1.0, "N")
    assert "\n" not in str(info.value)
    with pytest.raises(ValueError, match="frequency must be finite and > 0"):
        mechanical_point(*synthetic(0), 0.0, "N")


def test_nan_samples_are_dropped() -> None:
    t, x, y = synthetic(2)
    y[::7] = np.nan
    assert mechanical_point(t, x, y, 1.0, "N").stiffness == pytest.approx(K_TRUE, abs=0.01)


def test_lockin_amplitude_convention() -> None:
    t = np.linspace(0, 3, 301)
    fit = lockin_amplitude(t, 1.5 + 2.0 * np.cos(2 * math.pi * t - 0.7), 1.0)  # lags by 0.7 rad
    assert fit.amplitude == pytest.approx(2.0 * np.exp(-0.7j), abs=1e-9) and fit.mean == pytest.approx(1.5)


# -- the drive's own part ------------------------------------------------------------------------------------

def _point(stiffness: complex, frequency_hz: float = 1.0, std: float = 0.01) -> FrequencyPoint:
    return FrequencyPoint(frequency_hz, stiffness, std, stiffness.real, stiffness.imag, stiffness.imag / stiffness.real,
                          0.0, stiffness.imag / (2 * math.pi * frequency_hz), "N")


def test_series_compliance_is_removed() -> None:
    drive = 5.0 + 0.1j
    measured = 1.0 / (1.0 / K_TRUE + 1.0 / drive)
    corrected = remove_series_compliance(_point(measured), drive)
    assert corrected.stiffness == pytest.approx(K_TRUE, abs=1e-12)
    assert corrected.loss_tangent == pytest.approx(0.4)
    assert corrected.stiffness_std > 0.01  # a compliant drive magnifies the measurement's scatter
    with pytest.raises(ValueError, match="not below the series stiffness"):
        remove_series_compliance(_point(6.0 + 0j), 5.0)


def test_free_air_effort_is_subtracted() -> None:
    friction = 0.05 + 0.3j  # effort per mm of motion with nothing between the jaws: mostly in phase with speed
    corrected = subtract_free_air(_point(K_TRUE + friction), _point(friction))
    assert corrected.stiffness == pytest.approx(K_TRUE)
    with pytest.raises(ValueError, match="does not match"):
        subtract_free_air(_point(K_TRUE), _point(friction, frequency_hz=2.0))


def test_table_is_plain_json() -> None:
    response = FrequencyResponse((mechanical_point(*synthetic(0), 1.0, "N"),))
    row = json.loads(json.dumps(response.as_table()))[0]
    assert row["frequency_hz"] == 1.0 and row["effort_unit"] == "N"
    assert row["stiffness_magnitude"] == pytest.approx(abs(K_TRUE), abs=0.01)
    assert row["stiffness_phase_rad"] == pytest.approx(math.atan2(0.8, 2.0), abs=0.005)
    assert row["strain_ratio_magnitude"] is None


# -- on the mock rig -----------------------------------------------------------------------------------------

def squeeze_on_mock(name: str, periods: tuple[float, ...], *, preload_mm: float = 4.0, amplitude_mm: float = 1.0,
                    cycles: int = 3) -> tuple[list[FrequencyPoint], float, object]:
    """Raw frequency points of a catalogue object on the mock rig (streamer, limits, simulated clock)."""
    cfg = load_rig_config(overrides=[f"camera.synthetic.object={name}"])
    rig = build_rig(cfg)
    actuator, clock, world = rig.actuator, rig.clock, rig.world
    points = []
    try:
        actuator.connect()
        actuator.enable()
        contact = world.rest_width_mm
        actuator.set_contact(contact)
        for period in periods:
            move_to(actuator, clock, contact - preload_mm, 5.0, 100.0)
            trace = StimulusStreamer(actuator, clock, 100.0).run(
                SqueezeWaveform(contact - preload_mm, amplitude_mm, period), cycles)
            points.append(mechanical_point(trace.measured_t, contact - trace.measured_mm, trace.effort,
                                           1.0 / period, trace.effort_unit))
    finally:
        rig.close(opening_mm=cfg.limits.max_opening_mm)
    return points, cfg.actuator.settings.jaw_stiffness_n_per_mm, world.spec


def test_mock_gripper_recovers_storage_and_loss_tangent_a_decade_apart() -> None:
    raw, fingers, spec = squeeze_on_mock("V1", (4.0, 0.4))
    reference, _, _ = squeeze_on_mock("RIGID", (4.0, 0.4), preload_mm=1.0)  # the drive measured on a rigid block
    for point, drive in zip(raw, reference):
        truth = spec.complex_stiffness(point.frequency_hz, 4.0)
        corrected = remove_series_compliance(point, drive.stiffness)
        assert corrected.storage == pytest.approx(truth.real, rel=0.10)
        assert corrected.loss_tangent == pytest.approx(truth.imag / truth.real, rel=0.10)
        assert drive.stiffness == pytest.approx(fingers, rel=0.01)  # the reference finds the 5 N/mm fingers
        # without the correction the fingers' compliance is taken for the object's: it looks softer
        assert point.storage < 0.96 * truth.real


def test_effort_falling_to_zero_is_flagged(caplog) -> None:
    with caplog.at_level("WARNING", logger="palpate.perception.frequency_response"):
        squeeze_on_mock("V2", (1.0,), preload_mm=0.2, amplitude_mm=2.0)
    assert "squeeze about a preload" in caplog.text


# -- the visible strain ----------------------------------------------------------------------------------------

PERIOD = 16.0
FRAMES = 128


def lagged_clip(lag_rad: float, **scene):
    t = np.arange(FRAMES)
    levels = 0.5 * (1 - np.cos(2 * np.pi * t / PERIOD - lag_rad))
    clip = make_squeeze_clip(levels=levels, n_frames=FRAMES, period_frames=PERIOD, size=(120, 160), **scene)
    command = 2.0 * 0.5 * (1 - np.cos(2 * np.pi * t / PERIOD))  # 2 mm deep raised cosine, no lag
    return clip, command


@pytest.mark.parametrize(("lag_rad", "scene"), [
    (0.3, {}),
    (0.3, {"tilt_deg": 20.0, "bulge": 0.9, "texture": "gravel", "seed": 3}),  # a bulge as strong as the squeeze
    (-0.5, {"tilt_deg": -8.0, "noise": 2.0, "seed": 5}),
])
def test_visual_strain_lag_is_recovered(lag_rad: float, scene: dict) -> None:
    clip, command = lagged_clip(lag_rad, deflection_px=2.0, **scene)
    ratio, lag = visual_strain_ratio(clip.video, PERIOD, command)
    assert lag == pytest.approx(lag_rad, abs=0.05)
    # axial strain at full squeeze eps, fundamental 0.5 eps, over the command's fundamental 1 mm; the lock-in
    # sees it in image (Eulerian) coordinates, 1 + eps larger at second order
    eps = clip.displacement_field.eps
    assert abs(ratio) == pytest.approx(0.5 * eps * (1 + eps), rel=0.10)


def test_visual_strain_bad_input() -> None:
    clip, command = lagged_clip(0.0, deflection_px=2.0)
    with pytest.raises(InputError, match="one per frame"):
        visual_strain_ratio(clip.video, PERIOD, command[:-1])
    with pytest.raises(InputError, match="does not move"):
        visual_strain_ratio(clip.video, PERIOD, np.ones(FRAMES))
    with pytest.raises(InputError, match="need >= 2"):
        visual_strain_ratio(clip.video[:24], PERIOD, command[:24])
    with pytest.raises(InputError, match=r"\(n, rows, cols\)"):
        visual_strain_ratio(clip.video[0], PERIOD, command)
