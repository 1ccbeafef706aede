"""The loop's typed vocabulary: statuses with exit codes, one error mapping, the trace by column, JSON at the edge."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from palpate.actuators.base import CommunicationError
from palpate.actuators.trace import TRACE_COLUMNS, Trace
from palpate.errors import DeviceError, OperatorStopError, PalpateError, SafetyStopError, UserError
from palpate.jsonable import to_json
from palpate.perception.errors import InputError
from palpate.policy.loop.damage import crushed, effort_fell
from palpate.policy.loop.decision import GraspDecision
from palpate.policy.loop.errors import DamageError, NoContactError, SchemaError
from palpate.policy.loop.rig import DamageSettings
from palpate.policy.loop.status import Status, after_safe_state, status_of
from palpate.sensing.errors import CameraError, SourceError, VideoFileError


def test_every_status_carries_its_exit_code_and_reads_as_its_word():
    codes = {s.value: s.exit_code for s in Status}
    assert codes == {"enough": 0, "error": 1, "bad_input": 2, "device_fault": 3, "camera_fault": 3, "rigid": 4,
                     "fragile": 5, "saturated": 6, "no_contact": 7, "dry_run_breach": 8, "operator_stop": 130}
    assert Status.ENOUGH == "enough" and f"{Status.FRAGILE}" == "fragile" and Status("rigid") is Status.RIGID
    assert json.dumps({"status": Status.NO_CONTACT}) == '{"status": "no_contact"}'


@pytest.mark.parametrize(("exc", "status"), [
    (DamageError("crushed", "peak fell"), Status.FRAGILE),
    (NoContactError("closed on air"), Status.NO_CONTACT),
    (SchemaError("no_contact", "pad felt nothing"), Status.NO_CONTACT),
    (OperatorStopError("stop"), Status.OPERATOR_STOP),
    (KeyboardInterrupt(), Status.OPERATOR_STOP),
    (CameraError("no new frame"), Status.CAMERA_FAULT),
    (CommunicationError("no answer"), Status.DEVICE_FAULT),
    (InputError("too few frames"), Status.BAD_INPUT),
    (VideoFileError("no such video file"), Status.BAD_INPUT),
    (ValueError("a bug"), Status.ERROR),
    (KeyError("a bug"), Status.ERROR),
])
def test_status_of_maps_each_error_family_and_calls_the_rest_a_bug(exc, status):
    got, reason = status_of(exc)
    assert got is status and reason
    if status is Status.ERROR:
        assert reason.startswith("bug:")


def test_error_names_and_families():
    assert issubclass(DamageError, SafetyStopError) and issubclass(NoContactError, PalpateError)
    assert issubclass(CameraError, SourceError) and issubclass(SourceError, DeviceError)
    assert issubclass(VideoFileError, UserError) and not issubclass(VideoFileError, DeviceError)
    assert SchemaError("bad_input", "x").status is Status.BAD_INPUT


def test_a_failed_safe_state_replaces_a_conclusion_but_not_a_fault():
    assert after_safe_state(Status.ENOUGH, "seen", []) == (Status.ENOUGH, "seen")
    status, reason = after_safe_state(Status.RIGID, "still", ["open: timeout"])
    assert status is Status.DEVICE_FAULT and "open: timeout" in reason
    assert after_safe_state(Status.OPERATOR_STOP, "stop", ["torque off: no answer"])[0] is Status.OPERATOR_STOP


def test_one_damage_rule_ignores_noise_and_unknown_efforts():
    dmg = DamageSettings(effort_tolerance=0.1, peak_effort_drop=0.3)
    assert crushed(10.0, 6.0, dmg) and not crushed(10.0, 8.0, dmg)
    assert not crushed(0.2, 0.12, dmg)  # a fall within the effort noise
    assert not crushed(float("nan"), 0.0, dmg) and not crushed(-float("inf"), 1.0, dmg)
    assert effort_fell(1.0, 0.0, 0.5, 0.1) and not effort_fell(1.0, 0.6, 0.5, 0.1)


def test_a_cycle_that_travelled_less_is_compared_at_the_previous_stroke_and_a_crush_never_is():
    """The rosbridge emulator under load: a late command stream, a 38 % shallower cycle, a 38 % lower peak."""
    dmg = DamageSettings(effort_tolerance=0.1, peak_effort_drop=0.3)
    assert crushed(1.38, 0.862, dmg)  # effort alone: taken for a crush
    assert not crushed(1.38, 0.862, dmg, previous_stroke_mm=2.0, stroke_mm=1.25)  # it pressed that much less
    assert crushed(1.38, 0.862, dmg, previous_stroke_mm=2.0, stroke_mm=2.4)  # gave way, jaws went deeper
    assert crushed(1.38, 0.5, dmg, previous_stroke_mm=2.0, stroke_mm=1.6)  # far below what 1.6 mm explains
    assert crushed(1.38, 0.862, dmg, previous_stroke_mm=float("nan"), stroke_mm=1.25)  # no stroke: effort alone


def test_trace_columns_by_name_and_round_trip_through_npz(tmp_path):
    trace = Trace()
    trace.append(0.0, 30.0, 0.001, 30.1, 0.0)
    trace.append(0.01, 29.5, 0.011, 29.7, 1.5)
    trace.append(0.02, None, 0.021, 29.6, float("nan"))
    assert len(trace) == 3 and trace[1].opening_mm == 29.7 and np.isnan(trace[2].commanded_mm)
    assert np.allclose(trace.opening_mm, [30.1, 29.7, 29.6]) and trace.since(1).t_s.tolist() == [0.01, 0.02]
    arrays = trace.to_arrays()
    assert sorted(arrays) == sorted(f"trace.{c}" for c in TRACE_COLUMNS)
    np.savez(tmp_path / "w.npz", **arrays)
    with np.load(tmp_path / "w.npz") as data:
        back = Trace.from_arrays(data)
    assert np.allclose(back.effort, trace.effort, equal_nan=True) and len(Trace.concatenate([trace, back])) == 6


def test_typed_results_become_the_same_json_keys_at_the_edge():
    decision = GraspDecision(graspable=True, category="soft", object_class=None, closing_past_contact_mm=2.0,
                             lift_effort=2.0, effort_unit="N", confidence=0.91234, reason="r", source="rules")
    plain = to_json(decision)
    assert set(plain) == {"graspable", "category", "class", "closing_past_contact_mm", "lift_effort",
                          "effort_unit", "confidence", "reason", "source"}
    assert plain["confidence"] == 0.912
    with_senses = to_json(dataclasses.replace(decision, senses=("touch",), force_from="touch"))
    assert with_senses["senses"] == ["touch"] and with_senses["force_from"] == "touch"
