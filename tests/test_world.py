"""World physics: force law, damping, permanent set, crush, fill effects."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from palpate.mocks.world import World
from palpate.mocks.catalogue import get_object


def squeeze(world: World, depth_mm: float, t0: float = 0.0) -> float:
    """Close slowly (quasi-static) to rest - depth and return the force there."""
    rest = world.spec.rest_width_mm
    world.update(rest + 1.0, t0)
    world.update(rest - depth_mm, t0 + 100.0)
    world.update(rest - depth_mm, t0 + 101.0)  # at rest: no damping
    return world.force_n()


def test_no_force_without_contact() -> None:
    world = World(get_object("F1"))
    world.update(70.0, 0.0)
    assert world.force_n() == 0.0 and not world.touching and world.compression_mm == 0.0


def test_linear_force_law() -> None:
    world = World(get_object("F2"))
    assert squeeze(world, 0.25) == pytest.approx(40.0 * 0.25)
    assert world.strain == pytest.approx(0.25 / 60.0)


def test_nonlinear_exponent_stiffens() -> None:
    spec = get_object("B1")
    f1, f2 = squeeze(World(spec), 1.0), squeeze(World(spec), 2.0)
    assert f2 / f1 == pytest.approx(2.0**spec.stiffness_exponent)


def test_damping_adds_force_while_compressing() -> None:
    spec = get_object("F2")
    world = World(spec)
    world.update(60.0, 0.0)
    world.update(59.9, 0.01)  # 10 mm/s
    assert world.force_n() == pytest.approx(40.0 * 0.1 + spec.damping_n_s_per_mm * 10.0)


def test_elastic_below_yield() -> None:
    world = World(get_object("F1"))
    squeeze(world, 10.0)
    world.update(80.0, 200.0)
    assert world.permanent_set_mm == 0.0 and world.rest_width_mm == 60.0


def test_clay_keeps_a_set_at_small_strain() -> None:
    spec = get_object("CLAY")
    world = World(spec)
    squeeze(world, 1.0)  # 2 % strain
    expected = spec.plastic_fraction * (1.0 - spec.yield_strain * spec.rest_width_mm)
    assert world.permanent_set_mm == pytest.approx(expected)
    world.update(60.0, 300.0)
    assert world.rest_width_mm == pytest.approx(50.0 - expected) and world.force_n() == 0.0
    world.update(50.0 - expected + 0.01, 400.0)
    assert not world.touching  # the jaws must close past the new rest width to touch


def test_cup_crush_collapses_force_and_leaves_large_set() -> None:
    spec = get_object("C1")
    world = World(spec)
    before = squeeze(world, 6.0)  # 7.5 % strain: just below the 8 % crush
    assert not world.crushed
    rest = spec.rest_width_mm
    world.update(rest - 8.0, 300.0)  # 10 %: crushed
    world.update(rest - 8.0, 301.0)
    assert world.crushed
    assert world.permanent_set_mm >= spec.crush_set_fraction * 8.0 - 1e-9
    assert world.force_n() < 0.2 * before


def test_fill_stiffens_and_changes_bulge() -> None:
    spec = get_object("C2")
    empty, full = World(spec, fill_index=0), World(spec, fill_index=4)
    assert squeeze(full, 1.0) == pytest.approx(spec.fill_stiffness_factor * squeeze(empty, 1.0))
    assert full.bulge_ratio == pytest.approx(spec.fill_bulge_ratio) and empty.bulge_ratio == pytest.approx(spec.bulge_ratio)
    assert full.bulge_ratio > empty.bulge_ratio + 0.5  # fuller: more fluid-like


def test_snapshot_geometry() -> None:
    spec = get_object("T1")
    world = World(spec)
    world.update(63.0, 0.0)
    snap = world.snapshot()
    assert snap.axial_scale == pytest.approx(0.9)
    assert snap.lateral_scale == pytest.approx(1.0 + spec.bulge_ratio * 0.1)
    assert snap.compression_mm == pytest.approx(7.0) and snap.touching


def test_bad_updates_and_fills_are_refused() -> None:
    world = World(get_object("F1"))
    world.update(50.0, 1.0)
    with pytest.raises(ValueError, match="cannot go"):
        world.update(50.0, 0.5)
    with pytest.raises(ValueError, match="finite"):
        world.update(math.nan, 2.0)
    with pytest.raises(ValueError, match="fill levels 0..3"):
        World(get_object("C4"), fill_index=4)


@pytest.mark.parametrize("name", ["F2", "B1"])  # linear (closed form) and nonlinear (bisection)
def test_contact_through_a_series_spring_balances_forces(name: str) -> None:
    world = World(get_object(name))
    rest = world.rest_width_mm
    jaw, force = world.contact_opening(rest - 3.0, 5.0)
    assert rest - 3.0 < jaw < rest
    assert force == pytest.approx(5.0 * (jaw - (rest - 3.0)), rel=1e-9)
    assert force == pytest.approx(world.elastic_force_n(rest - jaw), rel=1e-6)
    assert world.contact_opening(rest + 1.0, 5.0) == (rest + 1.0, 0.0)


# -- the standard linear solid (issue 15) ------------------------------------------------------------------

def _sine_response(world: World, frequency_hz: float, mean_mm: float, amplitude_mm: float, dt: float,
                   cycles: int = 6) -> tuple[complex, complex]:
    """Drive the jaws with a sine compression; complex amplitudes of compression and force over the last cycles."""
    rest = world.rest_width_mm
    t = np.arange(0.0, cycles / frequency_hz + dt / 2, dt)
    x = mean_mm + amplitude_mm * np.sin(2 * math.pi * frequency_hz * t)
    force = np.empty_like(t)
    for i, (ti, xi) in enumerate(zip(t, x)):
        world.update(rest - xi, float(ti))
        force[i] = world.force_n()
    keep = t >= 2.0 / frequency_hz  # past the start transient
    w = 2 * math.pi * frequency_hz
    design = np.column_stack([np.ones(keep.sum()), np.cos(w * t[keep]), np.sin(w * t[keep])])

    def amplitude(y: np.ndarray) -> complex:
        coef = np.linalg.lstsq(design, y[keep], rcond=None)[0]
        return complex(coef[1], -coef[2])

    return amplitude(x), amplitude(force)


@pytest.mark.parametrize("name", ["V1", "V2", "V3"])
@pytest.mark.parametrize("frequency_hz", [0.25, 2.5])
def test_sls_force_under_a_sine_matches_the_complex_stiffness(name: str, frequency_hz: float) -> None:
    world = World(get_object(name))
    x, f = _sine_response(world, frequency_hz, mean_mm=4.0, amplitude_mm=0.5, dt=0.002)
    truth = world.spec.complex_stiffness(frequency_hz, 4.0)
    measured = f / x
    assert abs(measured) == pytest.approx(abs(truth), rel=0.02)
    assert abs(np.angle(measured) - np.angle(truth)) < 0.02 * abs(np.angle(truth)) + 1e-3


def test_parallel_dashpot_adds_its_loss_to_the_arm() -> None:
    spec = dataclasses.replace(get_object("V1"), damping_n_s_per_mm=0.05)
    x, f = _sine_response(World(spec), 1.0, mean_mm=4.0, amplitude_mm=0.5, dt=0.001)
    assert f / x == pytest.approx(spec.complex_stiffness(1.0, 4.0), rel=0.02)


def test_sls_relaxes_exactly_whatever_the_step() -> None:
    spec = get_object("V1")
    k, k1, tau = spec.stiffness_n_per_mm, spec.relaxation_stiffness_n_per_mm, spec.relaxation_time_s
    for step in (tau / 50, tau, 20 * tau):  # one update per step; the exponential update is exact for a hold
        world = World(spec)
        rest = world.rest_width_mm
        world.update(rest, 0.0)
        world.update(rest - 2.0, 0.0)  # a sudden squeeze meets both springs
        assert world.force_n() == pytest.approx((k + k1) * 2.0)
        t = 0.0
        while t < 3 * tau - 1e-12:
            t = min(t + step, 3 * tau)
            world.update(rest - 2.0, t)
            expected = k * 2.0 + k1 * 2.0 * math.exp(-t / tau)
            assert world.force_n() == pytest.approx(expected, rel=1e-9)
            assert world.snapshot().relaxation_force_n == pytest.approx(expected - k * 2.0, rel=1e-9)


def test_sls_ramp_is_exact_for_a_coarse_step() -> None:
    """A ramp at speed v for time T: the arm's force is k1 tau v (1 - exp(-T / tau)), in one update or many."""
    spec = get_object("V2")
    k1, tau = spec.relaxation_stiffness_n_per_mm, spec.relaxation_time_s
    forces = []
    for n in (1, 7, 500):
        world = World(spec)
        rest = world.rest_width_mm
        world.update(rest, 0.0)
        for i in range(1, n + 1):
            world.update(rest - 3.0 * i / n, 0.3 * i / n)  # 10 mm/s for 0.3 s
        forces.append(world.relaxation_force_n)
    assert forces == pytest.approx([k1 * tau * 10.0 * (1 - math.exp(-0.3 / tau))] * 3, rel=1e-9)


def test_sls_unloads_to_zero_force_not_a_pull() -> None:
    world = World(get_object("V2"))
    rest = world.rest_width_mm
    world.update(rest - 3.0, 0.0)  # starts relaxed at 3 mm
    world.update(rest - 0.5, 0.01)  # released fast: the arm pulls, the object cannot
    assert world.relaxation_force_n < -world.elastic_force_n(0.5)
    assert world.force_n() == 0.0 and world.touching


def test_sls_contact_through_a_series_spring_balances_forces() -> None:
    world = World(get_object("V1"))
    rest, k, k1 = world.rest_width_mm, world.spec.stiffness_n_per_mm, world.spec.relaxation_stiffness_n_per_mm
    drive = rest - 2.0
    settled = (5.0 * drive + k * rest) / (5.0 + k)  # two springs in series, once the arm has relaxed
    world.update(settled, 0.0)
    world.update(settled, 100.0)
    assert world.contact_opening(drive, 5.0)[0] == pytest.approx(settled, abs=1e-9)
    jaw, force = world.contact_opening(rest - 4.0, 5.0)  # a sudden extra squeeze: the arm's spring answers too
    instant = world.elastic_force_n(rest - jaw) + world.relaxation_force_n + k1 * ((rest - jaw) - world.compression_mm)
    assert force == pytest.approx(5.0 * (jaw - (rest - 4.0)), rel=1e-9)
    assert force == pytest.approx(instant, rel=1e-6)
    assert jaw == pytest.approx(settled - 2.0 * 5.0 / (5.0 + k + k1), abs=1e-9)  # the jaws meet k + k1, not k
