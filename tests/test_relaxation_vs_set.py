"""A relaxing object is not a damaged one: the damage rule tells stress relaxation from a permanent set.

A viscoelastic object (the catalogue's gel V1, a standard linear solid)
holds less effort after the jaws have rested on it than when they first
stopped, and comes back to rest after a squeeze with its relaxed part still
pulling: both look like the effort fall of a permanent set, yet both
recover within a few relaxation times.  Clay takes a real set, which does
not recover.  The rule (policy/loop/damage.py, window.py, probe.py):

* the baseline for later rests is the still reference window's rest effort,
  and its fall from the contact's is recorded as ``relaxation``;
* within a window each cycle's rest is compared with the previous cycle's;
* a fall after a window (or a press, or the spectroscopy phase) is read
  again after ``damage.recovery_hold_s`` at rest, and only a fall that
  persists is a set.
"""

from __future__ import annotations

import pytest

from palpate.mocks.catalogue import get_object
from palpate.policy.loop.probe import run_probe
from palpate.policy.loop.records import RunWriter, read_run
from palpate.policy.loop.rig import build_rig, load_rig_config
from palpate.policy.loop.status import Status


def _probe(tmp_path, name: str, *overrides: str):
    cfg = load_rig_config(overrides=[f"camera.synthetic.object={name}", *overrides])
    writer = RunWriter(tmp_path, name)
    result = run_probe(build_rig(cfg), writer=writer)
    return result, read_run(writer.path)


#: a firmer contact than the shipped 0.05 N, so the relaxation under it stands clear of the effort noise
FIRM_CONTACT = "probe.contact.effort_threshold=0.3"


def test_a_relaxing_gel_is_probed_to_the_end_and_its_relaxation_recorded(tmp_path):
    spec = get_object("V1")
    assert spec.is_viscoelastic and spec.yield_strain is None and spec.crush_strain is None  # nothing to damage
    result, run = _probe(tmp_path, "V1", FIRM_CONTACT)
    assert result.status is Status.ENOUGH, result.reason
    (relaxed,) = run.of("relaxation")
    assert relaxed["still_rest_effort"] < 0.8 * relaxed["contact_rest_effort"]  # it did relax while held
    assert run.of("grip_check")  # the presses' rests recovered too


def test_with_the_shipped_light_contact_the_gel_recovers_after_each_window(tmp_path):
    result, run = _probe(tmp_path, "V1")
    assert result.status is Status.ENOUGH, result.reason
    contact = run.of("contact")[0]["rest_effort"]
    rests = [w["rest_effort"] for w in run.of("window") if w["index"] >= 0]
    assert min(rests) < 0.5 * contact  # each of these read alone would be a set; the hold saw them recover


@pytest.mark.parametrize("hold_s", [0.0, 1.0])
def test_clay_still_takes_a_set_whatever_the_recovery_hold(tmp_path, hold_s: float):
    result, _ = _probe(tmp_path, "CLAY", f"probe.damage.recovery_hold_s={hold_s}")
    assert result.status is Status.FRAGILE and "permanent set" in result.reason
    assert ("still after a 1 s hold" in result.reason) == (hold_s > 0)  # the hold read it again, and it stayed


def test_without_the_recovery_hold_the_gel_relaxing_after_a_press_reads_as_a_set(tmp_path):
    """The hold is what tells them apart: with it off the gel's slow recovery is taken for damage."""
    result, _ = _probe(tmp_path, "V1", "probe.damage.recovery_hold_s=0")
    assert result.status is Status.FRAGILE and "permanent set" in result.reason
