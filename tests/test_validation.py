"""Config dataclasses validate on construction, from the metadata the YAML loader reads.

Every config class of palpate is found by walking the package (a dataclass
with a range or choice in its fields' metadata, one named ``*Config``,
``*Settings``, ``*Params``, ``*Section``, ``*Limits``, ``*Preset`` or
``*Labels``, the loader's schemas, and every dataclass their fields hold),
so a new config class that does not derive from
:class:`palpate.config.Validated` fails :func:`test_every_config_class_validates`.
For each, one out-of-range value and one value of the wrong type must raise
:class:`ConfigError` naming the field.
"""

from __future__ import annotations

import dataclasses
import importlib
import importlib.resources
import math
import pkgutil
import re
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Union

import pytest

import palpate
from palpate.config import ConfigError, FieldError, Validated, check_fields, parse_config

LAYERS = ("actuators", "sensing", "perception", "policy", "mocks")
BOUND_KEYS = ("ge", "gt", "le", "lt")
CONFIG_NAME = re.compile(r"(Config|Settings|Params|Section|Limits|Preset|Labels)$")
#: schemas the loader reads whose names do not say so
LOADER_SCHEMAS = ("palpate.mocks.catalogue.Catalogue",)


def _qualname(cls: type) -> str:
    return f"{cls.__module__}.{cls.__qualname__}"


def _modules() -> list[Any]:
    names = [info.name for info in pkgutil.walk_packages(palpate.__path__, "palpate.")]
    for layer in LAYERS:
        package = importlib.import_module(f"palpate.{layer}")
        names += [info.name for info in pkgutil.walk_packages(package.__path__, f"palpate.{layer}.")]
    return [importlib.import_module(name) for name in names]


def _nested_dataclasses(tp: Any) -> list[type]:
    out = [tp] if isinstance(tp, type) and dataclasses.is_dataclass(tp) else []
    for arg in typing.get_args(tp):
        out += _nested_dataclasses(arg)
    return out


def discover_config_classes() -> dict[str, type]:
    """Every config dataclass of palpate, by qualified name."""
    found: dict[str, type] = {}
    for module in _modules():
        for obj in vars(module).values():
            if not (isinstance(obj, type) and dataclasses.is_dataclass(obj) and obj.__module__ == module.__name__):
                continue
            constrained = any(set(f.metadata) & {*BOUND_KEYS, "choices"} for f in dataclasses.fields(obj))
            if constrained or CONFIG_NAME.search(obj.__name__) or _qualname(obj) in LOADER_SCHEMAS:
                found[_qualname(obj)] = obj
    todo = list(found.values())
    while todo:
        for hint in typing.get_type_hints(todo.pop()).values():
            for inner in _nested_dataclasses(hint):
                if _qualname(inner) not in found:
                    found[_qualname(inner)] = inner
                    todo.append(inner)
    return dict(sorted(found.items()))


CLASSES = discover_config_classes()
CHECKED = dict(CLASSES)


def _harvest() -> dict[type, Any]:
    """One valid instance per dataclass type, from the shipped configs (for classes with required fields)."""
    from palpate.config import load_config
    from palpate.mocks.catalogue import Catalogue, default_catalogue_path
    from palpate.policy.loop.rig import load_rig_config
    from palpate.policy.trials.dataset import TrialLabels

    from palpate.actuators.dynamixel_config import CalibrationRecord
    from palpate.mocks.dynamixel_emulator import JawMechanics

    roots: list[Any] = [load_config(default_catalogue_path(), Catalogue), TrialLabels(object="C2", trial=1),
                        CalibrationRecord(date="2026-12-19T21:40:00Z", points=((1000.0, 0.0), (2000.0, 80.0))),
                        JawMechanics(ticks_closed=2500, ticks_open=1500, bend=0.2)]
    rigs = Path(str(importlib.resources.files("palpate.configs") / "rigs"))
    roots += [load_rig_config(path) for path in sorted(rigs.glob("*.yaml"))]
    found: dict[type, Any] = {}

    def walk(value: Any) -> None:
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            found.setdefault(type(value), value)
            for f in dataclasses.fields(value):
                walk(getattr(value, f.name))
        elif isinstance(value, dict):
            for item in value.values():
                walk(item)
        elif isinstance(value, (list, tuple)):
            for item in value:
                walk(item)

    for root in roots:
        walk(root)
    return found

HARVESTED = _harvest()


def example(cls: type) -> Any:
    """A valid instance: the defaults, else one found in the shipped configs."""
    if cls in HARVESTED:
        return HARVESTED[cls]
    try:
        return cls()
    except TypeError:
        pytest.fail(f"{_qualname(cls)}: no example instance (add one to the shipped configs or to _harvest)")


def _strip_optional(tp: Any) -> Any:
    if typing.get_origin(tp) in (Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        return args[0] if len(args) == 1 else None
    return tp


def out_of_range(cls: type) -> tuple[str, Any] | None:
    """A field with a bound and a value of its type just beyond it, or None."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = _strip_optional(hints[f.name])
        if tp not in (int, float) or not f.init:
            continue
        for key in BOUND_KEYS:
            if key in f.metadata:
                bound = f.metadata[key]
                value = bound - 1 if key in ("ge", "gt") else bound + 1
                return f.name, int(math.floor(value)) if tp is int else float(value)
    for f in dataclasses.fields(cls):
        if "choices" in f.metadata and _strip_optional(hints[f.name]) is str:
            return f.name, "not-one-of-the-choices"
    return None


def wrong_type(cls: type) -> tuple[str, Any]:
    """A field and a value of another type than its hint allows."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init:
            continue
        tp = _strip_optional(hints[f.name])
        if tp in (int, float, bool):
            return f.name, "not a number"
        if tp is str or typing.get_origin(tp) is Literal:
            return f.name, 12345
        if typing.get_origin(tp) in (tuple, dict) or (isinstance(tp, type) and dataclasses.is_dataclass(tp)):
            return f.name, 3.5
    pytest.fail(f"{_qualname(cls)}: no field of a checkable type")


def test_discovery_finds_the_config_classes():
    names = {name.rsplit(".", 1)[1] for name in CLASSES}
    expected = {"FilterSettings", "AnalysisSettings", "RelaxationParams", "TrainingSettings", "SafetyLimits",
                "SceneConfig", "MockGripperConfig", "ObjectSpec", "PadConfig", "Catalogue", "ContactSettings",
                "DecisionSettings", "TrialLabels", "Pose", "Lighting", "Geometry"}
    assert expected <= names, expected - names


@pytest.mark.parametrize("name", CHECKED)
def test_every_config_class_validates(name):
    assert issubclass(CLASSES[name], Validated), f"{name}: derive it from palpate.config.Validated"


#: classes with a bounded or choice field (the others have only types to check: see the next test)
RANGED = [name for name, cls in CLASSES.items() if out_of_range(cls) is not None]


@pytest.mark.parametrize("name", RANGED)
def test_out_of_range_value_is_refused_naming_the_field(name):
    cls = CLASSES[name]
    key, value = out_of_range(cls)
    with pytest.raises(ConfigError, match=rf"^{re.escape(key)}: must be "):
        dataclasses.replace(example(cls), **{key: value})


@pytest.mark.parametrize("name", CHECKED)
def test_wrong_type_is_refused_naming_the_field(name):
    cls = CLASSES[name]
    key, value = wrong_type(cls)
    with pytest.raises(ConfigError, match=rf"^{re.escape(key)}(\[\d+\])?: (expected|must be one of)"):
        dataclasses.replace(example(cls), **{key: value})


@pytest.mark.parametrize("name", CHECKED)
def test_valid_examples_pass_the_field_check(name):
    check_fields(example(CLASSES[name]))


# --------------------------------------------------------------------------- the rules themselves


def test_the_issue_example():
    from palpate.perception.matched_filter import FilterSettings

    with pytest.raises(ConfigError, match=r"^gain: must be >= 0.0, got -3$"):
        FilterSettings(gain=-3)
    with pytest.raises(FieldError) as info:
        FilterSettings(max_harmonic=2.5)
    assert info.value.key == "max_harmonic" and info.value.problem.startswith("expected")


@dataclass(frozen=True)
class Sample(Validated):
    count: int = field(default=3, metadata={"ge": 1})
    speed: float = field(default=1.0, metadata={"gt": 0, "le": 10})
    mode: Literal["a", "b"] = "a"
    name: str = field(default="x", metadata={"choices": ("x", "y")})
    size: tuple[int, int] = field(default=(16, 16), metadata={"ge": 16})
    gains: tuple[float, ...] = (1.0,)
    limit: float | None = field(default=None, metadata={"ge": 0})
    flag: bool = True
    table: dict[str, float] = field(default_factory=dict, metadata={"ge": 0})
    free: Any = None

    def __post_init__(self) -> None:
        if self.count > 100:
            raise ValueError("count: must not exceed 100 (relation checked after the fields)")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"count": 0}, "count: must be >= 1, got 0"),
        ({"count": 2.0}, "count: expected an integer, got 2.0"),
        ({"count": True}, "count: expected an integer, got True"),
        ({"speed": 0}, "speed: must be > 0, got 0"),
        ({"speed": math.inf}, "speed: must be a finite number, got inf"),
        ({"speed": "fast"}, "speed: expected a number, got 'fast'"),
        ({"mode": "c"}, "mode: must be one of 'a', 'b', got 'c'"),
        ({"name": "z"}, "name: must be one of x, y, got 'z'"),
        ({"size": (16, 8)}, "size[1]: must be >= 16, got 8"),
        ({"size": (16,)}, "size: expected 2 items, got 1"),
        ({"size": 16}, "size: expected a tuple, got 16"),
        ({"gains": (1.0, "x")}, "gains[1]: expected a number, got 'x'"),
        ({"limit": -1.0}, "limit: must be >= 0, got -1.0"),
        ({"flag": "yes"}, "flag: expected true or false, got 'yes'"),
        ({"table": {"k": -2.0}}, "table['k']: must be >= 0, got -2.0"),
        ({"count": 101}, "count: must not exceed 100"),
    ],
)
def test_each_rule_names_the_field(kwargs, message):
    with pytest.raises(ValueError) as info:
        Sample(**kwargs)
    assert str(info.value).startswith(message), str(info.value)


def test_accepted_values_match_the_loader():
    import numpy as np

    sample = Sample(count=np.int64(4), speed=3, size=[16, 32], limit=None, free=object(), flag=np.bool_(False))
    assert sample.speed == 3 and sample.size == [16, 32]


@dataclass(frozen=True)
class BadDefault(Validated):
    ok: float = 1.0
    threshold: float = field(default=-1.0, metadata={"gt": 0})  # a bad default: only construction sees it


@dataclass(frozen=True)
class Outer(Validated):
    inner: BadDefault = field(default_factory=lambda: BadDefault(threshold=1.0))


def test_a_construction_error_inside_the_loader_names_file_and_line():
    with pytest.raises(ConfigError, match=r"^f.yaml:2: inner.threshold: must be > 0, got -1.0$"):
        parse_config("inner:\n  ok: 2.0\n", Outer, source="f.yaml")
    with pytest.raises(ConfigError, match=r"^f.yaml:1: \(top level\): count: must not exceed 100"):
        parse_config("count: 101\n", Sample, source="f.yaml")


def test_relational_checks_run_after_the_field_checks():
    from palpate.actuators.limits import SafetyLimits

    with pytest.raises(ConfigError, match="max_speed_mm_s: must be a finite number"):
        SafetyLimits(0.0, 10.0, 1.0, math.nan, None, "N", None)
    with pytest.raises(ValueError, match="must be below max_opening_mm"):
        SafetyLimits(10.0, 5.0, 1.0, None, None, "N", None)
    with pytest.raises(ConfigError, match="effort_unit: expected a string"):
        SafetyLimits(0.0, 10.0, 1.0, None, None, None, None)
