"""The closed loop on the mock rig, for every catalogue object (and C2 at each fill level).

Expected statuses come from each object's physics, not from running the loop:
rigid when the object is effectively undeformable (k >= 1000 N/mm); fragile
when it yields (permanent set) at a force below the grip check's proof
effort and within the allowed closing; otherwise enough.  Limits are checked
on the recorded trace (measured openings and efforts in the run folder).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from palpate.actuators.trace import Trace
from palpate.mocks.objects import ObjectSpec
from palpate.mocks.catalogue import load_catalogue
from palpate.policy.loop import probe as probe_module
from palpate.policy.loop.probe import ProbeResult, run_probe
from palpate.policy.loop.records import RunRecords, RunWriter, read_run
from palpate.policy.loop.recording import read_window
from palpate.policy.loop.rig import RigConfig, build_rig, load_rig_config

CATALOGUE = load_catalogue()
CASES = [(name, None) for name in CATALOGUE] + [("C2", fill) for fill in range(1, CATALOGUE["C2"].fill_levels)]


def case_id(case: tuple[str, int | None]) -> str:
    name, fill = case
    return name if fill is None else f"{name}-fill{fill}"


def expected_status(spec: ObjectSpec, fill: int | None, cfg: RigConfig) -> str:
    """What the physics says the probe must conclude."""
    if spec.stiffness_at(fill) >= 1000.0:
        return "rigid"
    if spec.yield_strain is not None:
        width = spec.rest_width_mm
        yield_compression = spec.yield_strain * width
        force_at_yield = spec.stiffness_at(fill) * yield_compression**spec.stiffness_exponent
        proof = cfg.probe.grip_check.proof_factor * cfg.decision.lift_effort
        allowed = min(cfg.decision.max_closing_fraction * width, cfg.limits.max_amplitude_mm)
        if force_at_yield < proof and yield_compression < allowed:
            return "fragile"
    return "enough"


@dataclass
class Probed:
    cfg: RigConfig
    spec: ObjectSpec
    fill: int | None
    result: ProbeResult
    run: RunRecords
    min_jaw_mm: float  # narrowest fingertip opening the world ever saw
    crushed: bool
    torque_on: bool


@pytest.fixture(scope="module")
def probe(tmp_path_factory):
    cache: dict[tuple[str, int | None], Probed] = {}
    out = tmp_path_factory.mktemp("runs")

    def run(name: str, fill: int | None) -> Probed:
        if (name, fill) not in cache:
            cfg = load_rig_config(overrides=[f"camera.synthetic.object={name}",
                                             f"camera.synthetic.fill={'null' if fill is None else fill}"])
            rig = build_rig(cfg)
            world = rig.world
            narrowest = [math.inf]
            update = world.update

            def recording_update(opening_mm: float, t: float) -> None:
                narrowest[0] = min(narrowest[0], opening_mm)
                update(opening_mm, t)

            world.update = recording_update  # the truth: every jaw position the world was put in
            writer = RunWriter(out, f"{name}-{fill}")
            result = run_probe(rig, writer=writer)
            cache[(name, fill)] = Probed(cfg, world.spec, fill, result, read_run(writer.path), narrowest[0],
                                         world.crushed, rig.actuator.actuator.torque_on)
        return cache[(name, fill)]

    return run


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_right_status_within_six_windows(probe, case):
    p = probe(*case)
    assert p.result.status == expected_status(p.spec, p.fill, p.cfg), p.result.reason
    assert 1 <= len(p.result.windows) <= 6
    assert p.run.complete and p.run.stop["status"] == p.result.status
    assert not p.torque_on and p.result.safe_state == []


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_limits_hold_on_the_recorded_trace(probe, case):
    p = probe(*case)
    lim = p.cfg.limits
    contact = p.run.of("contact")[0]["opening_mm"]
    measured = []
    for event in p.run.events:
        if event.get("file"):
            measured.append(read_window(p.run.path, event["file"]).trace)  # window traces and the grip check's alike
    data = Trace.concatenate(measured)
    opening, effort = data.opening_mm, data.effort
    assert np.nanmin(opening) >= lim.min_opening_mm - lim.fault_margin_mm
    assert np.nanmax(opening) <= lim.max_opening_mm + lim.fault_margin_mm
    assert contact - np.nanmin(opening) <= lim.max_amplitude_mm + lim.fault_margin_mm
    assert np.nanmax(effort) <= lim.max_effort
    assert p.result.limits.respected and p.result.limits.commands_clamped == 0


def _first_enough(p: Probed) -> tuple[float, float]:
    line = next(w for w in p.result.windows if w.action == "enough")
    return line.amplitude_mm, line.gain


@pytest.mark.parametrize("name", ["F1", "F2", "RIGID"])
def test_an_elastic_object_records_no_relaxation(probe, name):
    """Only a viscoelastic object's rest effort falls while the jaws hold still (tests/test_relaxation_vs_set.py)."""
    assert not probe(name, None).run.of("relaxation")


def test_stiff_foam_needs_more_amplitude_or_gain_than_soft_foam(probe):
    a1, g1 = _first_enough(probe("F1", None))
    a2, g2 = _first_enough(probe("F2", None))
    assert (a2, g2) > (a1, g1)


def test_rigid_block_ends_rigid_at_the_largest_setting(probe):
    p = probe("RIGID", None)
    assert p.result.status == "rigid" and p.result.windows[-1].action == "rigid"
    assert p.result.decision.category == "rigid" and p.result.decision.graspable


@pytest.mark.parametrize("case", [c for c in CASES if c[0] in ("CLAY", "C1", "C2")], ids=case_id)
def test_clay_and_cups_stop_at_the_first_permanent_set_before_crushing(probe, case):
    p = probe(*case)
    assert p.result.status == "fragile" and "permanent set" in p.result.reason
    assert not p.crushed
    if p.spec.crush_strain is not None:
        strain = (p.spec.rest_width_mm - p.min_jaw_mm) / p.spec.rest_width_mm
        assert strain < p.spec.crush_strain
    assert p.result.decision.category == "fragile"


@pytest.mark.parametrize("case", [c for c in CASES if CATALOGUE[c[0]].crush_strain is not None], ids=case_id)
def test_nothing_is_crushed(probe, case):
    p = probe(*case)
    assert not p.crushed
    assert (p.spec.rest_width_mm - p.min_jaw_mm) / p.spec.rest_width_mm < p.spec.crush_strain


def test_decisions_differ_between_soft_rigid_and_fragile(probe):
    soft, rigid, fragile = (probe(n, None).result.decision for n in ("F1", "RIGID", "C1"))
    assert (soft.category, rigid.category, fragile.category) == ("soft", "rigid", "fragile")
    closings = [d.closing_past_contact_mm for d in (soft, rigid, fragile)]
    assert len({round(c, 2) for c in closings}) == 3
    assert soft.graspable and rigid.graspable
    assert rigid.closing_past_contact_mm < 1.0 < soft.closing_past_contact_mm


def test_measured_statistics_have_uncertainties_and_stiffness_is_force_grounded(probe):
    p = probe("F1", None)
    nu = p.result.statistics["nu"]
    assert 0.0 < nu["value"] < 1.0 and 0.0 < nu["std"] < 0.05 and nu["windows"] >= 2
    stiff = p.result.stiffness
    # the gripper sees the object in series with its 5 N/mm fingers: k_s = k * 5 / (k + 5)
    k = p.spec.stiffness_at(None)
    assert stiff.unit == "N/mm" and stiff.slope == pytest.approx(k * 5 / (k + 5), rel=0.1)


def test_run_folder_holds_the_resolved_config_and_device(probe):
    run = probe("F1", None).run
    assert run.start["config"]["camera"]["synthetic"]["object"] == "F1"
    assert run.start["device"]["model"] == "MockGripper" and run.start["seed"] == 0
    windows = run.of("window")
    assert [w["index"] for w in windows] == list(range(len(windows)))
    window = read_window(run.path, windows[0]["file"])
    n = window.frames.shape[0]
    assert window.frames.shape[1:] == (96, 128) and window.frame_t.shape == (n,)
    assert np.all(np.diff(window.frame_t) > 0)
    (reference,) = run.of("reference")
    assert read_window(run.path, reference["file"]).frames.shape[1:] == (96, 128)
    assert Path(run.path, reference["files"]["video"]).is_file()


@pytest.mark.parametrize("case", CASES, ids=case_id)
def test_the_still_reference_is_analysed_once_per_gain_and_only_for_a_gain_tried(probe, case):
    """A ``reference_analysis`` record is an analysis that ran; a reason showing the contrast had one before it."""
    events = [e for e in probe(*case).run.events if e.get("event") in ("reference_analysis", "ramp")]
    analysed: list[float] = []
    for k, event in enumerate(events):
        if event["event"] == "reference_analysis":
            assert event["gain"] not in analysed
            # asked for by the ramp event that follows it, or for the gain tried just before (flow scaling)
            near = [e["gain"] for e in events[max(k - 1, 0):k + 2] if e["event"] == "ramp"]
            assert event["gain"] in near, (event, near)
            analysed.append(event["gain"])
        elif "x still" in event["reason"]:
            assert event["gain"] in analysed, event


def test_the_lazy_still_reference_takes_the_decisions_the_eager_one_took(probe, monkeypatch, tmp_path):
    """F1 read eagerly (the reference analysed at every gain tried): the same windows, fewer reference analyses."""
    lazy = probe("F1", None)
    original = probe_module.observation

    def eager(rec, analysis, null_energy=0.0):
        return original(rec, analysis, null_energy() if callable(null_energy) else null_energy)

    monkeypatch.setattr(probe_module, "observation", eager)
    writer = RunWriter(tmp_path, "F1-eager")
    result = run_probe(build_rig(lazy.cfg), writer=writer)
    analysed = [e["gain"] for e in read_run(writer.path).of("reference_analysis")]

    def lines(windows):
        return [(w.window, w.amplitude_mm, w.gain, w.action, w.energy, w.snr, w.nu) for w in windows]

    assert lines(lazy.result.windows) == lines(result.windows)
    assert lazy.result.status == result.status and lazy.result.statistics == result.statistics
    assert set(analysed) == {e["gain"] for e in lazy.run.of("ramp")}  # eager: every gain tried
    assert {e["gain"] for e in lazy.run.of("reference_analysis")} < set(analysed)
