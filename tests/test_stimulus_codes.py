"""Stimulus families (issue 15): multi-sine, m-sequence and stepped-sine squeezes respect the limits.

* Hypothesis properties for every family, as for the raised cosine: depth in
  ``0..A``, opening never above contact, speed (on a dense grid, from the
  positions themselves) never above ``peak_speed_mm_s``, a start at contact
  with zero speed, periodic repetitions;
* the spectrum: the multi-sine's power is on its lines and flat, the
  m-sequence's below its chip rate with the smoothed chip's envelope, each
  stepped sine's at its own frequency; the m-sequence's circular
  autocorrelation is two-valued;
* streaming every family through a real GuardedActuator over the mock
  gripper never sends a setpoint beyond the window, step or speed limit, and
  a waveform that passes ``check`` is sent unclamped;
* ``achieved_depth`` recovers the mock's known first-order lag and gain.
"""

from __future__ import annotations

import cmath
import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from palpate.actuators.base import LimitError
from palpate.actuators.limits import GuardedActuator, SafetyLimits
from palpate.actuators.stimulus import SqueezeWaveform, StimulusStreamer, StreamTrace, Waveform
from palpate.actuators.stimulus_codes import (
    RAMP_FRACTION,
    MultisineWaveform,
    PrbsWaveform,
    SteppedSineWaveform,
    achieved_depth,
    m_sequence,
    speed_matched_period_s,
    waveform_from_settings,
)
from palpate.mocks.catalogue import get_object
from palpate.mocks.clock import SimulatedClock
from palpate.mocks.gripper import MockGripper
from palpate.mocks.gripper_config import MockGripperConfig
from palpate.mocks.world import World

EXAMPLES = 100  # per property (the waveforms are cheap; the streaming properties use fewer)
STREAM_EXAMPLES = 25  # per family: each streams through the simulated gripper
ROUNDING = 1e-9


# -- strategies -----------------------------------------------------------------------------------------------
@st.composite
def depth_ranges(draw: st.DrawFn) -> tuple[float, float]:
    contact = draw(st.floats(0.5, 150.0))
    return contact, draw(st.floats(0.0, 1.0)) * min(contact, 20.0)


@st.composite
def multisines(draw: st.DrawFn) -> MultisineWaveform:
    contact, amplitude = draw(depth_ranges())
    harmonics = tuple(draw(st.lists(st.integers(1, 24), min_size=1, max_size=6, unique=True)))
    return MultisineWaveform(contact, amplitude, draw(st.floats(0.05, 20.0)), harmonics, draw(st.integers(0, 3)))


@st.composite
def prbs_codes(draw: st.DrawFn) -> PrbsWaveform:
    contact, amplitude = draw(depth_ranges())
    return PrbsWaveform(contact, amplitude, draw(st.floats(0.005, 1.0)), draw(st.integers(2, 7)),
                        draw(st.integers(0, 50)))


@st.composite
def stepped_sines(draw: st.DrawFn) -> SteppedSineWaveform:
    contact, amplitude = draw(depth_ranges())
    periods = tuple(draw(st.lists(st.floats(0.05, 5.0), min_size=1, max_size=4, unique=True)))
    return SteppedSineWaveform(contact, amplitude, periods, draw(st.integers(1, 3)))


any_waveform = st.one_of(multisines(), prbs_codes(), stepped_sines())


def _feature_s(wave: Waveform) -> float:
    """The shortest time over which the waveform changes appreciably, s."""
    if isinstance(wave, MultisineWaveform):
        return wave.period_s / max(wave.harmonics)
    if isinstance(wave, PrbsWaveform):
        return wave.ramp_s
    return min(wave.periods_s)


def _dense_times(wave: Waveform, repetitions: float = 2.0, per_feature: int = 64) -> np.ndarray:
    n = int(math.ceil(repetitions * wave.period_s / _feature_s(wave) * per_feature)) + 1
    return np.linspace(-0.25 * wave.period_s, repetitions * wave.period_s, n)


# -- properties of every family --------------------------------------------------------------------------------
@settings(max_examples=EXAMPLES, deadline=None)
@given(any_waveform, st.floats(-10.0, 200.0))
def test_depth_within_zero_and_amplitude_and_opening_never_above_contact(wave: Waveform, t: float) -> None:
    times = np.append(_dense_times(wave), t)
    depth = wave.depth_at(times)
    opening = wave.opening_at(times)
    assert np.all(depth >= 0.0) and np.all(depth <= wave.amplitude_mm)
    assert np.all(opening <= wave.contact_mm)
    assert np.all(opening >= wave.contact_mm - wave.amplitude_mm)
    assert np.all(depth[times <= 0] == 0.0)
    assert isinstance(wave.depth_at(t), float)


@settings(max_examples=EXAMPLES, deadline=None)
@given(any_waveform)
def test_speed_never_exceeds_the_stated_peak_on_a_dense_grid(wave: Waveform) -> None:
    times = _dense_times(wave)
    depth = np.asarray(wave.depth_at(times))
    peak = wave.peak_speed_mm_s
    # from the positions alone (mean value theorem): what the limiter sees between two setpoints
    moved = np.abs(np.diff(depth)) / np.diff(times)
    assert moved.max() <= peak * (1 + ROUNDING) + 1e-9
    velocity = np.asarray(wave.velocity_at(times))
    assert np.abs(velocity).max() <= peak * (1 + ROUNDING) + 1e-12
    # velocity_at is the derivative of the opening (central differences well inside each piece)
    h = 1e-6 * _feature_s(wave)
    inner = times[times > 2 * h]
    slope = -(np.asarray(wave.depth_at(inner + h)) - np.asarray(wave.depth_at(inner - h))) / (2 * h)
    assert np.abs(slope - np.asarray(wave.velocity_at(inner))).max() <= 1e-4 * peak + 1e-6
    # and the peak is reached, not just bounded (within the dense grid's resolution)
    assert np.abs(velocity).max() >= 0.99 * peak


@settings(max_examples=EXAMPLES, deadline=None)
@given(any_waveform, st.integers(0, 30))
def test_starts_and_repeats_at_contact_with_zero_speed(wave: Waveform, repetition: int) -> None:
    t = repetition * wave.period_s
    peak = wave.peak_speed_mm_s
    assert wave.depth_at(t) <= 1e-9 * wave.amplitude_mm + 1e-12
    assert wave.opening_at(t) == pytest.approx(wave.contact_mm, abs=1e-9 * wave.contact_mm)
    assert abs(wave.velocity_at(t)) <= 1e-7 * peak + 1e-12
    # finite difference just after the start: it begins gently (no jump in speed)
    h = 1e-5 * _feature_s(wave)
    slope = (wave.opening_at(h) - wave.opening_at(0.0)) / h
    assert abs(slope) <= 1e-3 * peak + 1e-9


@settings(max_examples=EXAMPLES, deadline=None)
@given(any_waveform, st.integers(1, 4))
def test_every_repetition_is_the_same(wave: Waveform, shift: int) -> None:
    times = _dense_times(wave, repetitions=1.0, per_feature=16)
    times = times[times > 0]
    later = times + shift * wave.period_s
    assert np.abs(np.asarray(wave.depth_at(later)) - np.asarray(wave.depth_at(times))).max() <= (
        1e-9 * wave.amplitude_mm + 1e-12)
    assert np.abs(np.asarray(wave.velocity_at(later)) - np.asarray(wave.velocity_at(times))).max() <= (
        1e-7 * wave.peak_speed_mm_s + 1e-12)


def test_every_family_is_a_waveform_and_checks_its_limits() -> None:
    waves = [MultisineWaveform(40.0, 2.0, 1.0, (1, 2, 3)), PrbsWaveform(40.0, 2.0, 0.1, 4),
             SteppedSineWaveform(40.0, 2.0, (1.0, 0.5), 2), SqueezeWaveform(40.0, 2.0, 1.0)]
    for wave in waves:
        assert isinstance(wave, Waveform)
        peak = wave.peak_speed_mm_s
        wave.check(max_amplitude_mm=2.0, max_speed_mm_s=peak)  # at the limits: allowed
        wave.check(max_amplitude_mm=None, max_speed_mm_s=None)
        with pytest.raises(LimitError, match=r"amplitude 2 mm exceeds max_amplitude_mm 1\.5"):
            wave.check(max_amplitude_mm=1.5, max_speed_mm_s=None)
        with pytest.raises(LimitError, match=rf"peak speed {peak:.3g} mm/s .* exceeds max_speed_mm_s {0.9 * peak:g}"):
            wave.check(max_amplitude_mm=None, max_speed_mm_s=0.9 * peak)


# -- multi-sine ------------------------------------------------------------------------------------------------
@settings(max_examples=EXAMPLES, deadline=None)
@given(multisines())
@example(MultisineWaveform(1.0, 1.0, 1.0, (2, 4), seed=1))  # two nearly equal minima: the grid's lowest is not
def test_multisine_power_lies_on_its_equal_lines_and_spans_the_depth_range(wave: MultisineWaveform) -> None:
    n = max(256, 64 * max(wave.harmonics))
    t = wave.period_s * np.arange(n) / n
    depth = np.asarray(wave.depth_at(t + wave.period_s))  # a whole repetition (after the first)
    power = np.abs(np.fft.rfft(depth)) ** 2
    non_dc = power[1:].sum()
    lines = power[list(wave.harmonics)]
    assert wave.frequencies_hz == pytest.approx([k / wave.period_s for k in wave.harmonics])
    if wave.amplitude_mm > 1e-6:
        assert lines.sum() >= 0.9999 * non_dc
        assert lines.min() >= (1 - 1e-6) * lines.max()  # flat: every line carries the same power
        fine = np.asarray(wave.depth_at(np.linspace(wave.period_s, 2 * wave.period_s, 4 * n)))
        assert fine.max() == pytest.approx(wave.amplitude_mm, rel=1e-3)  # the whole allowed depth is used
        assert fine.min() <= 1e-9 * wave.amplitude_mm


def test_one_harmonic_is_the_raised_cosine() -> None:
    t = np.linspace(-0.5, 3.0, 2001)
    coded, sine = MultisineWaveform(30.0, 1.5, 0.7, (1,)), SqueezeWaveform(30.0, 1.5, 0.7)
    assert np.abs(coded.opening_at(t) - sine.opening_at(t)).max() <= 1e-12
    assert np.abs(coded.velocity_at(t) - sine.velocity_at(t)).max() <= 1e-9
    assert coded.peak_speed_mm_s == pytest.approx(sine.peak_speed_mm_s, rel=1e-8)
    assert coded.crest_factor == pytest.approx(math.sqrt(2), rel=1e-9)


@pytest.mark.parametrize("k", [5, 8, 16, 32])
def test_multisine_phases_give_a_low_crest_factor(k: int, rng: np.random.Generator) -> None:
    wave = MultisineWaveform(40.0, 2.0, 1.0, tuple(range(1, k + 1)))
    depth = np.asarray(wave.depth_at(np.linspace(0.0, 1.0, 64 * k, endpoint=False)))
    measured = 0.5 * (depth.max() - depth.min()) / depth.std()
    assert measured == pytest.approx(wave.crest_factor, rel=2e-3)
    assert measured <= 1.6  # random phases give about 2 to 3.5 for these line counts
    randoms = []
    for _ in range(20):
        phases = rng.uniform(0, 2 * np.pi, k)
        u = np.linspace(0.0, 1.0, 64 * k, endpoint=False)
        s = np.cos(2 * np.pi * np.outer(u, np.arange(1, k + 1)) + phases).sum(axis=1)
        randoms.append(0.5 * (s.max() - s.min()) / s.std())
    assert measured < min(randoms)


def test_multisine_seed_is_reproducible() -> None:
    a = MultisineWaveform(40.0, 2.0, 1.0, (1, 2, 3, 5, 7), seed=3)
    b = MultisineWaveform(40.0, 2.0, 1.0, [7, 5, 3, 2, 1], seed=3)  # order of the lines does not matter
    t = np.linspace(0, 2, 500)
    assert b.harmonics == (1, 2, 3, 5, 7)
    assert np.array_equal(a.depth_at(t), b.depth_at(t))


# -- m-sequence ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("order", range(2, 17))
def test_m_sequence_is_maximal_balanced_and_two_valued(order: int) -> None:
    chips = m_sequence(order)
    n = 2**order - 1
    assert chips.shape == (n,) and chips[0] == 0 and set(np.unique(chips)) <= {0, 1}
    assert int(chips.sum()) == 2 ** (order - 1)  # one more 1 than 0s
    c = 1.0 - 2.0 * chips  # +-1
    spectrum = np.fft.fft(c)
    autocorrelation = np.rint(np.fft.ifft(spectrum * np.conj(spectrum)).real).astype(int)
    assert autocorrelation[0] == n
    assert np.all(autocorrelation[1:] == -1)  # two-valued: the defining property (hence period exactly n)


def test_m_sequence_seeds_are_shifts_of_one_code() -> None:
    base = m_sequence(6, 0)
    seen = set()
    for seed in range(31):
        chips = m_sequence(6, seed)
        assert chips[0] == 0
        shifts = [s for s in range(base.size) if np.array_equal(np.roll(base, -s), chips)]
        assert len(shifts) == 1
        seen.add(shifts[0])
    assert len(seen) == 31  # every zero-chip start once: 2**(6-1) - 1 of them


@settings(max_examples=EXAMPLES, deadline=None)
@given(prbs_codes())
def test_prbs_follows_its_chips_and_carries_its_power_below_the_chip_rate(wave: PrbsWaveform) -> None:
    assert RAMP_FRACTION == 1.0  # the envelope below is the whole-chip raised-cosine ramp's
    per_chip = 64
    n = wave.n_chips * per_chip
    t = wave.period_s + wave.period_s * np.arange(n) / n
    depth = np.asarray(wave.depth_at(t))
    # at each chip boundary the depth is the chip's level
    assert np.allclose(depth[::per_chip], wave.amplitude_mm * wave.chips, atol=1e-9 * wave.amplitude_mm + 1e-12)
    assert wave.period_s == pytest.approx(wave.chip_s * (2**wave.order - 1))
    if wave.amplitude_mm < 1e-6:
        return
    power = np.abs(np.fft.rfft(depth)) ** 2
    lines = power[1:wave.n_chips]
    assert len(wave.frequencies_hz) == wave.n_chips - 1
    assert wave.frequencies_hz[0] == pytest.approx(1 / wave.period_s)
    assert lines.sum() >= 0.99 * power[1:].sum()
    # flat code lines shaped by the smoothed chip (a Hann pulse of two chips): |D_k| / |H(k / T)| is constant
    x = 2.0 * np.arange(1, wave.n_chips) / wave.n_chips  # 2 f chip_s
    envelope = np.abs(np.sinc(x) / (1.0 - x**2))
    ratio = np.sqrt(lines) / envelope
    assert ratio.min() >= (1 - 1e-3) * ratio.max()


# -- stepped sine ----------------------------------------------------------------------------------------------
@settings(max_examples=EXAMPLES, deadline=None)
@given(stepped_sines())
def test_stepped_sine_plays_whole_squeezes_at_each_period(wave: SteppedSineWaveform) -> None:
    steps = wave.steps()
    assert [s[2] for s in steps] == list(wave.periods_s)
    assert steps[0][0] == 0.0 and steps[-1][1] == pytest.approx(wave.period_s)
    assert all(a[1] == b[0] for a, b in zip(steps, steps[1:]))
    assert wave.frequencies_hz == pytest.approx([1 / p for p in wave.periods_s])
    assert wave.peak_speed_mm_s == pytest.approx(math.pi * wave.amplitude_mm / min(wave.periods_s))
    for start, end, period in steps:
        assert end - start == pytest.approx(wave.cycles * period)
        assert wave.depth_at(start) <= 1e-9 * wave.amplitude_mm + 1e-12
        assert abs(wave.velocity_at(start)) <= 1e-7 * wave.peak_speed_mm_s + 1e-12
        if wave.amplitude_mm < 1e-6:
            continue
        n = 32 * wave.cycles
        t = start + (end - start) * (np.arange(n) + 0.5) / n  # inside the step, clear of its ends
        power = np.abs(np.fft.rfft(np.asarray(wave.depth_at(t)))) ** 2
        assert power[wave.cycles] >= (1 - 1e-9) * power[1:].sum()  # all of it at 1 / period
        assert np.asarray(wave.depth_at(start + period / 2)) == pytest.approx(wave.amplitude_mm)


# -- argument checks and selection by settings -----------------------------------------------------------------
@pytest.mark.parametrize(
    ("build", "field"),
    [
        (lambda: MultisineWaveform(40.0, 1.0, 1.0, ()), "harmonics"),
        (lambda: MultisineWaveform(40.0, 1.0, 1.0, (1, 1)), "harmonics"),
        (lambda: MultisineWaveform(40.0, 1.0, 1.0, (0, 2)), "harmonics"),
        (lambda: MultisineWaveform(40.0, 1.0, 1.0, (1.5,)), "harmonics"),
        (lambda: MultisineWaveform(40.0, 1.0, 1.0, "12"), "harmonics"),
        (lambda: MultisineWaveform(40.0, 1.0, -1.0, (1,)), "period_s"),
        (lambda: MultisineWaveform(40.0, 1.0, 1.0, (1,), seed=-1), "seed"),
        (lambda: MultisineWaveform(40.0, 50.0, 1.0, (1,)), "amplitude_mm"),
        (lambda: MultisineWaveform(math.nan, 1.0, 1.0, (1,)), "contact_mm"),
        (lambda: PrbsWaveform(40.0, 1.0, 0.0, 5), "chip_s"),
        (lambda: PrbsWaveform(40.0, 1.0, 0.1, 1), "order"),
        (lambda: PrbsWaveform(40.0, 1.0, 0.1, 17), "order"),
        (lambda: PrbsWaveform(40.0, 1.0, 0.1, 5.0), "order"),
        (lambda: PrbsWaveform(40.0, -1.0, 0.1, 5), "amplitude_mm"),
        (lambda: SteppedSineWaveform(40.0, 1.0, (), 2), "periods_s"),
        (lambda: SteppedSineWaveform(40.0, 1.0, (1.0, -0.5), 2), "periods_s"),
        (lambda: SteppedSineWaveform(40.0, 1.0, (1.0, 1.0), 2), "periods_s"),
        (lambda: SteppedSineWaveform(40.0, 1.0, (1.0,), 0), "cycles"),
        (lambda: SteppedSineWaveform(0.0, 0.0, (1.0,), 1), "contact_mm"),
    ],
)
def test_bad_arguments_are_refused_naming_the_field(build, field: str) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(ValueError, match=rf"^{field}:"):
        build()


def test_waveforms_from_settings() -> None:
    sine = waveform_from_settings("sine", 40.0, 2.0, 0.8)
    assert sine == SqueezeWaveform(40.0, 2.0, 0.8)
    multi = waveform_from_settings("multisine", 40.0, 2.0, 0.8, harmonics=[1, 3, 4], seed=2)
    assert multi == MultisineWaveform(40.0, 2.0, 0.8, (1, 3, 4), 2)
    prbs = waveform_from_settings("prbs", 40.0, 2.0, 3.1, order=5)
    assert isinstance(prbs, PrbsWaveform) and prbs.chip_s == pytest.approx(0.1) and prbs.period_s == pytest.approx(3.1)
    stepped = waveform_from_settings("stepped", 40.0, 2.0, 2.0)
    assert isinstance(stepped, SteppedSineWaveform) and stepped.periods_s == pytest.approx((2.0, 1.0, 0.5, 0.2))
    custom = waveform_from_settings("stepped", 40.0, 2.0, 2.0, periods_s=[1.0, 0.4], cycles=2)
    assert custom.steps() == ((0.0, 2.0, 1.0), (2.0, 2.8, 0.4))
    for kind in ("sine", "multisine", "prbs", "stepped"):
        wave = waveform_from_settings(kind, 40.0, 2.0, 1.0)
        assert isinstance(wave, Waveform) and wave.depth_at(0.0) == 0.0 and wave.frequencies_hz
    with pytest.raises(ValueError, match=r"^kind: unknown stimulus 'chirp'; choose one of sine, multisine"):
        waveform_from_settings("chirp", 40.0, 2.0, 1.0)
    with pytest.raises(ValueError, match=r"^order: not a setting of the 'multisine' stimulus"):
        waveform_from_settings("multisine", 40.0, 2.0, 1.0, order=5)
    with pytest.raises(ValueError, match=r"^order: must be within 2\.\.16"):
        waveform_from_settings("prbs", 40.0, 2.0, 1.0, order=40)


@pytest.mark.parametrize(("kind", "params"), [("sine", {}), ("multisine", {}), ("multisine", {"harmonics": (1, 4)}),
                                              ("prbs", {}), ("prbs", {"order": 6, "seed": 3})])
def test_a_speed_matched_code_is_exactly_as_fast_as_the_sine(kind: str, params: dict) -> None:
    sine = SqueezeWaveform(40.0, 2.5, 0.25)
    repetition = speed_matched_period_s(kind, 0.25, **params)
    wave = waveform_from_settings(kind, 40.0, 2.5, repetition, **params)
    assert wave.period_s == pytest.approx(repetition)
    assert wave.peak_speed_mm_s == pytest.approx(sine.peak_speed_mm_s, rel=1e-12)
    if kind == "prbs":
        assert wave.chip_s == pytest.approx(0.125)  # half the sine's period: its fastest alternation is that sine
    # on a dense grid the code moves no faster than the sine
    t = np.linspace(0.0, wave.period_s, 200_001)
    assert np.abs(np.diff(np.asarray(wave.depth_at(t)))).max() / (t[1] - t[0]) <= sine.peak_speed_mm_s * (1 + 1e-9)
    with pytest.raises(ValueError, match="^kind: no speed-matched repetition for 'stepped'"):
        speed_matched_period_s("stepped", 0.25)


# -- streaming through the limiter over the mock gripper --------------------------------------------------------
CONTACT_MM = 60.0  # the F1 foam's rest width: the jaws touch it at this opening


class RecordingGripper(MockGripper):
    """The simulated gripper, recording each setpoint it is sent with its clock time (s, mm)."""

    def __init__(self, *args, **kwargs) -> None:  # type: ignore[no-untyped-def]
        super().__init__(*args, **kwargs)
        self.sent: list[tuple[float, float]] = []

    def _command_opening(self, opening_mm: float) -> None:
        self.sent.append((self.clock.now(), opening_mm))
        super()._command_opening(opening_mm)


def _mock_rig(limits: SafetyLimits, tau_s: float = 0.03) -> tuple[GuardedActuator, RecordingGripper, SimulatedClock]:
    clock = SimulatedClock()
    config = MockGripperConfig(tau_s=tau_s, initial_opening_mm=CONTACT_MM, substep_s=0.002)
    gripper = RecordingGripper(World(get_object("F1")), clock, config)
    guard = GuardedActuator(gripper, limits, clock)
    guard.connect()
    guard.enable()
    guard.set_contact(CONTACT_MM)
    return guard, gripper, clock


@st.composite
def mock_limits(draw: st.DrawFn) -> SafetyLimits:
    return SafetyLimits(
        min_opening_mm=draw(st.floats(1.0, 55.0)),
        max_opening_mm=draw(st.floats(65.0, 110.0)),
        max_amplitude_mm=draw(st.floats(0.2, 20.0)),
        max_speed_mm_s=draw(st.floats(2.0, 100.0)),
        max_effort=None,
        effort_unit="N",
        max_step_mm=draw(st.one_of(st.none(), st.floats(0.05, 5.0))),
        rate_horizon_s=draw(st.floats(0.01, 0.2)),
    )


def _family(kind: str, amplitude: float, scale_s: float, choice: int) -> Waveform:
    """A short waveform of ``kind`` (one repetition lasts at most a couple of seconds)."""
    if kind == "multisine":
        return MultisineWaveform(CONTACT_MM, amplitude, 2.0 * scale_s, ((1,), (1, 2, 3), (1, 2, 3, 5, 7))[choice % 3])
    if kind == "prbs":
        order = 2 + choice % 3
        return PrbsWaveform(CONTACT_MM, amplitude, 2.0 * scale_s / (2**order - 1), order, seed=choice)
    return SteppedSineWaveform(CONTACT_MM, amplitude, (scale_s, scale_s / 2, scale_s / 5), 1 + choice % 2)


def _assert_setpoints_within(limits: SafetyLimits, sent: list[tuple[float, float]]) -> None:
    low, high = limits.window(CONTACT_MM)
    previous_t, previous = 0.0, CONTACT_MM
    for t, opening in sent:
        slack = ROUNDING * max(1.0, abs(previous))
        assert low - slack <= opening <= high + slack
        assert abs(opening - previous) <= limits.max_speed_mm_s * min(t - previous_t, limits.rate_horizon_s) + slack
        if limits.max_step_mm is not None:
            assert abs(opening - previous) <= limits.max_step_mm + slack
        previous_t, previous = t, opening


@pytest.mark.parametrize("kind", ["multisine", "prbs", "stepped"])
@settings(max_examples=STREAM_EXAMPLES, deadline=None)
@given(
    limits=mock_limits(),
    fraction=st.floats(0.0, 2.0),  # of the allowed amplitude: above 1 the guard must clamp
    scale_s=st.floats(0.2, 1.0),
    rate=st.sampled_from([30.0, 60.0, 100.0, 200.0]),
    choice=st.integers(0, 5),
)
def test_streamed_families_never_send_a_setpoint_beyond_the_limits(
    kind: str, limits: SafetyLimits, fraction: float, scale_s: float, rate: float, choice: int
) -> None:
    guard, gripper, clock = _mock_rig(limits)
    wave = _family(kind, min(fraction * limits.max_amplitude_mm, CONTACT_MM), scale_s, choice)
    trace = StimulusStreamer(guard, clock, rate).run(wave, cycles=1)
    assert gripper.sent, "the streamer sent nothing"
    _assert_setpoints_within(limits, gripper.sent)
    assert np.nanmax(trace.measured_mm) <= CONTACT_MM + 1e-9  # never opened past contact
    deepest = CONTACT_MM - limits.max_amplitude_mm
    assert np.nanmin(trace.measured_mm) >= max(deepest, limits.min_opening_mm) - 1e-9
    # a waveform within the limits (checked as the loop does) is sent exactly as asked: nothing to clamp
    try:
        wave.check(max_amplitude_mm=limits.max_amplitude_mm, max_speed_mm_s=limits.max_speed_mm_s)
    except LimitError:
        return
    tick = 1.0 / rate
    fits = (tick <= limits.rate_horizon_s and CONTACT_MM - wave.amplitude_mm >= limits.min_opening_mm
            and (limits.max_step_mm is None or wave.peak_speed_mm_s * tick <= limits.max_step_mm))
    if fits:
        assert guard.clamp_count == 0
        sent = np.array([opening for _, opening in gripper.sent])
        assert np.allclose(sent, trace.commanded_mm, atol=1e-12)


def test_a_too_deep_or_too_fast_code_is_clamped_by_the_guard() -> None:
    limits = SafetyLimits(5.0, 100.0, 2.0, 30.0, None, "N", None)
    guard, gripper, clock = _mock_rig(limits)
    wave = PrbsWaveform(CONTACT_MM, 4.0, 0.05, 4)  # 4 mm deep (2 allowed), peak 126 mm/s (30 allowed)
    with pytest.raises(LimitError):
        wave.check(max_amplitude_mm=limits.max_amplitude_mm, max_speed_mm_s=limits.max_speed_mm_s)
    trace = StimulusStreamer(guard, clock, 100.0).run(wave, cycles=1)
    assert trace.commanded_mm.min() == pytest.approx(CONTACT_MM - 4.0, abs=1e-6)  # asked for
    assert guard.clamp_count > 0
    _assert_setpoints_within(limits, gripper.sent)
    assert min(opening for _, opening in gripper.sent) >= CONTACT_MM - 2.0 - 1e-9


# -- achieved depth ---------------------------------------------------------------------------------------------
def _trace(measured_t: np.ndarray, measured_mm: np.ndarray) -> StreamTrace:
    n = measured_t.size
    return StreamTrace(t=measured_t, commanded_mm=np.zeros(n), measured_t=measured_t, measured_mm=measured_mm,
                       effort=np.full(n, np.nan), effort_unit="N", overruns=0, skipped=0, max_lateness_s=0.0,
                       rate_hz=10.0)


def test_achieved_depth_interpolates_the_measured_openings_only() -> None:
    t = np.array([0.0, 0.1, 0.2, 0.3, 0.4])
    opening = np.array([30.0, 29.0, np.nan, 27.0, 30.0])  # an unknown reading is left out
    depth = achieved_depth(_trace(t, opening), 30.0, np.array([-0.1, 0.0, 0.05, 0.2, 0.35, 0.4, 0.5, np.nan]))
    assert depth[1:6] == pytest.approx([0.0, 0.5, 2.0, 1.5, 0.0])
    assert np.isnan(depth[0]) and np.isnan(depth[6]) and np.isnan(depth[7])
    assert np.all(np.isnan(achieved_depth(_trace(t, np.full(5, np.nan)), 30.0, t)))


def test_achieved_depth_recovers_the_known_lag_and_gain_of_the_jaws() -> None:
    tau, rate, period = 0.05, 200.0, 2.0
    limits = SafetyLimits(5.0, 100.0, 5.0, 100.0, None, "N", None)
    guard, _, clock = _mock_rig(limits, tau_s=tau)
    wave = MultisineWaveform(CONTACT_MM, 3.0, period, (1, 2, 3, 5, 7))
    trace = StimulusStreamer(guard, clock, rate).run(wave, cycles=2)
    assert guard.clamp_count == 0
    n = 400
    frames = period + period * np.arange(n) / n  # the second repetition, "camera frames" off the tick times
    frames += 0.3 / rate
    achieved = achieved_depth(trace, CONTACT_MM, frames)
    commanded = np.asarray(wave.depth_at(frames))
    assert np.all(np.isfinite(achieved))
    for k, f in zip(wave.harmonics, wave.frequencies_hz):
        basis = np.exp(-2j * np.pi * k * (frames - period) / period)
        ratio = complex(achieved @ basis) / complex(commanded @ basis)
        w = 2 * math.pi * f
        truth = cmath.exp(-1j * w / (2 * rate)) / (1 + 1j * w * tau)  # held setpoints (half a tick) then the lag
        assert abs(ratio) == pytest.approx(abs(truth), rel=0.01)
        assert cmath.phase(ratio) == pytest.approx(cmath.phase(truth), abs=0.01)
