"""The object catalogue: schema checks with located errors and the paper's facts."""

from __future__ import annotations

import math

import pytest

from palpate.mocks.objects import ObjectSpec
from palpate.mocks.catalogue import get_object, load_catalogue, parse_catalogue
from palpate.config import ConfigError

NAMES = ["F1", "F2", "C1", "C2", "C3", "C4", "B1", "B2", "T1", "RIGID", "CLAY"]
VISCO_NAMES = ["V1", "V2", "V3"]  # the viscoelastic objects of issue 15 (standard linear solids)

ENTRY = """\
objects:
  X1:
    kind: foam
    rest_width_mm: 50
    rest_height_mm: 60
    stiffness_n_per_mm: 1.0
    bulge_ratio: 0.3
    texture_contrast: 10
    texture_scale_mm: 1.0
"""


def test_catalogue_has_all_objects_named_by_key() -> None:
    catalogue = load_catalogue()
    assert list(catalogue) == NAMES + VISCO_NAMES
    assert all(spec.name == name for name, spec in catalogue.items())


def test_fill_levels_follow_the_paper() -> None:
    levels = {name: get_object(name).fill_levels for name in NAMES}
    assert levels == {"F1": 0, "F2": 0, "C1": 5, "C2": 5, "C3": 7, "C4": 4, "B1": 7, "B2": 7,
                      "T1": 0, "RIGID": 0, "CLAY": 0}
    assert get_object("B1").fill_ml(6) == pytest.approx(6 * 94.0)


def test_f1_is_far_softer_than_f2_but_bulges_more() -> None:
    f1, f2 = get_object("F1"), get_object("F2")
    assert f2.stiffness_at() > 50 * f1.stiffness_at()
    assert f1.bulge_at() > f2.bulge_at()


def test_c2_bulge_is_monotone_in_fill_and_strongest() -> None:
    def span(name: str) -> float:
        spec = get_object(name)
        return spec.bulge_at(spec.fill_levels - 1) - spec.bulge_at(0)

    c2 = get_object("C2")
    bulges = [c2.bulge_at(i) for i in range(c2.fill_levels)]
    assert all(b < c for b, c in zip(bulges, bulges[1:]))
    assert span("C2") > 2 * max(span(n) for n in ["C1", "C3", "C4", "B1", "B2"])


@pytest.mark.parametrize("group", [["C1", "C2", "C3", "C4"], ["B1", "B2", "T1"]])
def test_groups_are_mutually_distinct(group: list[str]) -> None:
    keys = {(get_object(n).stiffness_n_per_mm, get_object(n).bulge_ratio, get_object(n).texture_contrast)
            for n in group}
    assert len(keys) == len(group)


def test_fragility_is_derived_from_crush_strain() -> None:
    fragile = {name for name in NAMES if get_object(name).fragile}
    assert fragile == {"C1", "C2"}
    stated = ObjectSpec(kind="foam", rest_width_mm=10, rest_height_mm=10, stiffness_n_per_mm=1,
                        bulge_ratio=0.1, texture_contrast=5, texture_scale_mm=1, fragile=True)
    assert stated.fragile is True


def test_rigid_and_clay() -> None:
    rigid, clay = get_object("RIGID"), get_object("CLAY")
    assert rigid.bulge_ratio == 0.0 and rigid.compression_for_force(40.0) < 0.01
    assert clay.yield_strain is not None and clay.yield_strain <= 0.01 and clay.plastic_fraction > 0.9


def test_fill_index_checks() -> None:
    c1 = get_object("C1")
    assert c1.check_fill(None) == 0 and c1.check_fill(4) == 4
    with pytest.raises(ValueError, match="fill levels 0..4"):
        c1.check_fill(5)
    with pytest.raises(ValueError, match="not a container"):
        get_object("F1").check_fill(0)


def test_unknown_object_lists_known_names() -> None:
    with pytest.raises(ValueError, match="unknown object 'X9'.*F1, F2"):
        get_object("X9")


def test_loads_from_a_file(tmp_path) -> None:
    path = tmp_path / "objs.yaml"
    path.write_text(ENTRY)
    assert load_catalogue(path)["X1"].rest_width_mm == 50.0


@pytest.mark.parametrize(
    ("edit", "pattern"),
    [
        (("bulge_ratio: 0.3", "bulge_ratio: 3.5"), r"objs.yaml:7: objects.X1.bulge_ratio: must be <= 2"),
        (("bulge_ratio: 0.3", "bulge_ratio: 0.3\n    squishiness: 2"), r"objs.yaml:8: objects.X1.squishiness: unknown key"),
        (("kind: foam", "kind: jelly"), r"objs.yaml:3: objects.X1.kind: must be one of"),
        (("stiffness_n_per_mm: 1.0", "stiffness_n_per_mm: soft"), r"objs.yaml:6: objects.X1.stiffness_n_per_mm: expected a number"),
        (("    texture_scale_mm: 1.0\n", ""), r"objs.yaml:3: objects.X1.texture_scale_mm: required key is missing"),
        (("bulge_ratio: 0.3", "bulge_ratio: 0.3\n    yield_strain: 0.2\n    crush_strain: 0.1"), r"objs.yaml:3: objects.X1: yield_strain"),
        (("bulge_ratio: 0.3", "bulge_ratio: 0.3\n    fill_levels: 1"), r"objs.yaml:3: objects.X1: fill_levels"),
    ],
)
def test_errors_name_key_file_and_line(tmp_path, edit: tuple[str, str], pattern: str) -> None:
    path = tmp_path / "objs.yaml"
    path.write_text(ENTRY.replace(*edit))
    with pytest.raises(ConfigError, match=pattern):
        load_catalogue(path)


def test_name_must_match_key() -> None:
    with pytest.raises(ConfigError, match="objects.X1.name: must match its key"):
        parse_catalogue(ENTRY.replace("kind: foam", "kind: foam\n    name: Y"))


# -- viscoelastic objects (issue 15): the standard linear solid's truth -------------------------------------

def _sls(**extra) -> ObjectSpec:
    fields = dict(kind="gel", rest_width_mm=50, rest_height_mm=50, stiffness_n_per_mm=0.3, bulge_ratio=0.9,
                  texture_contrast=10, texture_scale_mm=1, relaxation_stiffness_n_per_mm=0.6, relaxation_time_s=0.12)
    fields.update(extra)
    return ObjectSpec(**fields)


def test_complex_stiffness_has_the_standard_linear_solid_limits() -> None:
    spec = _sls()
    k, k1, tau = 0.3, 0.6, 0.12
    slow, fast = spec.complex_stiffness(1e-6), spec.complex_stiffness(1e6)
    assert slow.real == pytest.approx(k, rel=1e-6) and abs(slow.imag) < 1e-5  # relaxed: the equilibrium spring
    assert fast.real == pytest.approx(k + k1, rel=1e-6) and abs(fast.imag) < 1e-5  # glassy: both springs
    corner = spec.complex_stiffness(1.0 / (2 * math.pi * tau))  # w tau = 1: k + k1/2 + i k1/2
    assert corner.real == pytest.approx(k + k1 / 2) and corner.imag == pytest.approx(k1 / 2)
    # the loss tangent peaks at w tau = sqrt(k / (k + k1)) at k1 / (2 sqrt(k (k + k1)))
    peak = spec.complex_stiffness(math.sqrt(k / (k + k1)) / (2 * math.pi * tau))
    assert peak.imag / peak.real == pytest.approx(k1 / (2 * math.sqrt(k * (k + k1))))


def test_complex_stiffness_adds_the_dashpot_and_the_tangent_of_a_nonlinear_spring() -> None:
    spec = _sls(relaxation_stiffness_n_per_mm=0.0, relaxation_time_s=0.0, damping_n_s_per_mm=0.05,
                stiffness_exponent=1.5)
    z = spec.complex_stiffness(2.0, compression_mm=4.0)
    assert z.real == pytest.approx(1.5 * 0.3 * 4.0**0.5)
    assert z.imag == pytest.approx(2 * math.pi * 2.0 * 0.05)
    with pytest.raises(ValueError, match="frequency"):
        spec.complex_stiffness(-1.0)
    with pytest.raises(ValueError, match="mean compression"):
        spec.complex_stiffness(1.0, compression_mm=0.0)


def test_catalogue_viscoelastic_objects_span_their_stated_loss_tangents() -> None:
    decade = [0.25, 0.5, 1.0, 2.5]
    stated = {"V1": (0.3, 0.6), "V2": (0.8, 1.5), "V3": (0.0, 0.1)}  # from their descriptions
    for name, (low, high) in stated.items():
        spec = get_object(name)
        assert spec.is_viscoelastic and not spec.fragile and spec.yield_strain is None
        tangents = [spec.complex_stiffness(f).imag / spec.complex_stiffness(f).real for f in decade]
        assert low <= min(tangents) and max(tangents) <= high, (name, tangents)
    assert not any(get_object(n).is_viscoelastic for n in NAMES)  # the other objects stay purely elastic


def test_relaxation_arm_needs_both_parameters() -> None:
    with pytest.raises(ValueError, match="relaxation_stiffness_n_per_mm and relaxation_time_s"):
        _sls(relaxation_time_s=0.0)
    with pytest.raises(ConfigError, match=r"objects.X1.relaxation_time_s: must be >= 0"):
        parse_catalogue(ENTRY + "    relaxation_stiffness_n_per_mm: 1.0\n    relaxation_time_s: -1\n")
