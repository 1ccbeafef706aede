"""The gentle-first ramp of A and G, fed with fake observations."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from palpate.policy.loop.ramp import Observation, Ramp
from palpate.policy.loop.rig import RampSettings

SETTINGS = RampSettings(
    amplitude_start_mm=0.5, amplitude_step_mm=1.0, amplitude_max_mm=2.5, gain_start=1.0, gain_factor=4.0,
    gain_max=16.0, energy_threshold=0.02, snr_threshold=1.0, null_ratio=5.0, saturation_scaling=0.6,
    clip_fraction=0.01,
)


def seen(ramp: Ramp, energy: float, *, flow: float = 0.1, snr: float = 10.0, null: float = 0.001,
         clip: float = 0.0, periodic: bool = True) -> Observation:
    return Observation(ramp.amplitude_mm, ramp.gain, energy, snr, flow, clip, null, periodic)


def test_enough_at_the_first_setting_stops_there():
    ramp = Ramp(SETTINGS)
    step = ramp.observe(seen(ramp, 0.05))
    assert step.action == "enough" and (step.amplitude_mm, step.gain) == (0.5, 1.0)


def test_gain_rises_before_amplitude_and_resets_with_it():
    ramp = Ramp(SETTINGS)
    actions = []
    for flow in (0.01, 0.04, 0.16):  # flow scales with G: not saturated, energy stays below
        actions.append(ramp.observe(seen(ramp, 0.001, flow=flow)).action)
    assert actions == ["raise_gain", "raise_gain", "raise_amplitude"]
    assert (ramp.amplitude_mm, ramp.gain) == (1.5, 1.0)


def test_nothing_visible_at_max_amplitude_and_gain_is_rigid():
    ramp = Ramp(SETTINGS)
    steps = []
    while True:
        step = ramp.observe(seen(ramp, 0.001, flow=0.01 * ramp.gain))
        steps.append(step)
        if step.action in ("enough", "rigid", "saturated"):
            break
    assert steps[-1].action == "rigid"
    assert steps[-1].amplitude_mm == 2.5 and steps[-1].gain == 16.0
    assert len(steps) == 3 * 3  # three amplitudes x three gains


def test_energy_no_higher_than_the_still_reference_is_not_enough():
    ramp = Ramp(SETTINGS)
    step = ramp.observe(seen(ramp, 0.05, null=0.02))  # 2.5 x the still window: noise made periodic
    assert step.action == "raise_gain"
    ramp2 = Ramp(SETTINGS)
    assert ramp2.observe(seen(ramp2, 0.05, periodic=False)).action == "raise_gain"


def test_flow_that_stops_scaling_with_gain_is_saturation_then_amplitude_rises():
    ramp = Ramp(SETTINGS)
    ramp.observe(seen(ramp, 0.01, flow=0.1, null=0.001))  # visible (10 x still) but E below threshold
    step = ramp.observe(seen(ramp, 0.015, flow=0.15, null=0.001))  # G x4, flow only x1.5
    assert step.action == "raise_amplitude" and "scaled the flow only" in step.reason
    assert ramp.gain == 1.0 and ramp.amplitude_mm == 1.5


def test_flow_of_noise_not_scaling_is_not_saturation():
    ramp = Ramp(SETTINGS)
    ramp.observe(seen(ramp, 0.001, flow=0.1, null=0.001))  # invisible: 1 x still
    step = ramp.observe(seen(ramp, 0.0012, flow=0.11, null=0.001))
    assert step.action == "raise_gain"


def test_clipping_at_the_first_gain_of_the_smallest_amplitude_is_saturated():
    ramp = Ramp(SETTINGS)
    step = ramp.observe(seen(ramp, 0.5, clip=0.2))
    assert step.action == "saturated" and step.final


def test_amplitude_ceiling_from_the_rig_caps_the_ramp():
    ramp = Ramp(SETTINGS, amplitude_max_mm=1.2)
    for _ in range(3):
        ramp.observe(seen(ramp, 0.0, flow=0.01 * ramp.gain, null=1.0))
    assert ramp.amplitude_mm == pytest.approx(1.2)
    with pytest.raises(ValueError, match="no room"):
        Ramp(SETTINGS, amplitude_max_mm=0.0)


def test_observation_at_another_setting_is_refused():
    ramp = Ramp(SETTINGS)
    with pytest.raises(ValueError, match="ramp is at"):
        ramp.observe(Observation(0.7, 1.0, 0.1, 10, 0.1))


def test_nan_statistics_count_as_nothing_seen():
    ramp = Ramp(SETTINGS)
    step = ramp.observe(seen(ramp, math.nan, snr=math.nan))
    assert step.action == "raise_gain" and "not measurable" in step.reason


class _LazyNull:
    """A still reference's E handed to the ramp as a callable; each call is logged as (observation, observe call)."""

    def __init__(self, calls: list[tuple[int, int]], index: int, energy: float, observing: list[int]) -> None:
        self.calls, self.index, self.energy, self.observing = calls, index, energy, observing

    def __call__(self) -> float:
        self.calls.append((self.index, self.observing[0]))
        return self.energy


def _run_both(script: list[tuple[float, float, float, float, float, bool]]):
    """Feed ``script`` (E, SNR, flow, clip, E_null, periodic per observation) to an eager and a lazy ramp in step.

    Returns both step lists, the lazy calls (observation index, index of the observe call that made it) and
    the lazy observations.
    """
    eager, lazy = Ramp(SETTINGS), Ramp(SETTINGS)
    calls: list[tuple[int, int]] = []
    observing = [0]
    eager_steps, lazy_steps, observations = [], [], []
    for i, (energy, snr, flow, clip, null, periodic) in enumerate(script):
        observing[0] = i
        at = (eager.amplitude_mm, eager.gain)
        eager_steps.append(eager.observe(Observation(*at, energy, snr, flow, clip, null, periodic)))
        obs = Observation(*at, energy, snr, flow, clip, _LazyNull(calls, i, null, observing), periodic)
        observations.append(obs)
        lazy_steps.append(lazy.observe(obs))
        if eager_steps[-1].final:
            break
    return eager_steps, lazy_steps, calls, observations


def test_the_still_reference_is_read_only_where_the_decision_turns_on_it():
    script = [
        (0.05, 10.0, 0.01, 0.0, 0.001, False),  # 0  A 0.5 G 1: not periodic: raise G, no E_null
        (0.001, 10.0, 0.04, 0.0, 0.001, True),  # 1  G 4: E below threshold, flow scales x4: raise G, no E_null
        (0.001, 10.0, 0.05, 0.0, 0.001, True),  # 2  G 16: flow x1.25: visible at G 4? reads obs 1's (1 x still: no)
        (0.05, 0.5, 0.01, 0.0, 0.001, True),    # 3  A 1.5 G 1: SNR below threshold: raise G, no E_null
        (0.05, 10.0, 0.04, 0.2, 0.001, True),   # 4  G 4: clipping: raise A, no E_null
        (0.05, 10.0, 0.01, 0.0, 0.02, True),    # 5  A 2.5 G 1: E above threshold: reads (2.5 x still: raise G)
        (0.8, 10.0, 0.04, 0.0, 0.001, True),    # 6  G 4: reads (800 x still): enough
    ]
    eager_steps, lazy_steps, calls, observations = _run_both(script)
    assert calls == [(1, 2), (5, 5), (6, 6)]
    actions = ["raise_gain", "raise_gain", "raise_amplitude", "raise_gain", "raise_amplitude", "raise_gain", "enough"]
    assert [s.action for s in lazy_steps] == [s.action for s in eager_steps] == actions
    assert [(s.amplitude_mm, s.gain) for s in lazy_steps] == [(s.amplitude_mm, s.gain) for s in eager_steps]
    # the reasons show a contrast only where it was read, and then the eager one
    assert [("x still" in s.reason) for s in lazy_steps] == [False, False, False, False, False, True, True]
    assert lazy_steps[6].reason == eager_steps[6].reason
    assert [o.known_reference_energy for o in observations] == [None, 0.001, None, None, None, 0.02, 0.001]


_VALUES = st.tuples(
    st.sampled_from([0.0, 0.001, 0.01, 0.03, 0.5, math.nan]),  # E around the threshold 0.02
    st.sampled_from([0.5, 2.0, 10.0, math.nan]),  # SNR around the threshold 1
    st.sampled_from([0.0, 0.01, 0.02, 0.05, 0.2, math.inf]),  # flow: scaling x4 per gain or not
    st.sampled_from([0.0, 0.0, 0.05]),  # clip fraction, limit 0.01
    st.sampled_from([0.0, 0.001, 0.01, 0.1]),  # E_null: contrast above and below 5
    st.booleans(),
)


@settings(max_examples=300, deadline=None)
@given(st.lists(_VALUES, min_size=1, max_size=20))
def test_a_lazy_still_reference_takes_the_eager_decisions(script):
    eager_steps, lazy_steps, calls, observations = _run_both(script)
    assert [(s.action, s.amplitude_mm, s.gain) for s in lazy_steps] == \
        [(s.action, s.amplitude_mm, s.gain) for s in eager_steps]
    read = [i for i, _ in calls]
    assert len(read) == len(set(read))  # each observation's E_null at most once
    for i, during in calls:
        # read for the observation being decided, or for the one before it at the same amplitude (saturation)
        assert during == i or (during == i + 1 and observations[i].amplitude_mm == observations[during].amplitude_mm
                               and observations[i].gain < observations[during].gain)
        obs = observations[i]
        assert obs.periodic and obs.snr >= SETTINGS.snr_threshold  # never read where the cheap tests decide
