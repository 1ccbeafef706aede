"""The grasp decision: from what the probe found to how (and whether) to grasp.

Rules (used when no trained model is configured; thresholds in
``decision:`` of the rig config):

* The probe's status gives the category: ``enough`` -> ``soft``
  (deformation seen and measured), ``rigid`` -> ``rigid`` (nothing seen at
  the largest stimulus), ``fragile`` -> ``fragile`` (a permanent set or a
  crush was detected).  Any other status (no contact, faults, operator
  stop, saturated) gives no advice: not graspable, category ``unknown``.
* The recommended closing past contact is the closing at which the effort
  reaches ``lift_effort`` on the measured effort-closing curve, capped by
  ``max_closing_fraction`` of the object's width and by the largest closing
  the grip check proved harmless.  For a fragile object it is
  ``fragile_margin`` times the largest closing that left no damage.
  Without effort sensing: ``rigid_closing_mm`` for rigid objects, the
  probed amplitude otherwise.
* Graspable: the recommended closing reaches ``lift_effort`` (or, without
  effort sensing, the object is not fragile).
* Confidence (0..1, rules).  Soft: the mean of three parts -- periodic
  flow well above threshold (SNR over twice its threshold counts fully),
  statistics converged (else 0.5), effort measured (else 0.5).  Rigid: 0.9
  when effort rose without visible motion, 0.6 without effort sensing.
  Fragile: 1.0 when the closing that did the damage was measured, else 0.8.
* The reason names what was sensed (``Findings.sense``): nu and visible
  deformation for vision, the pad's load against closing for touch.
* Closings are measured at the gripper's own position sensor, past the
  contact opening; with compliant fingers the object sees less.
* Damped, fluid-like: when the probe ran its spectroscopy phase
  (``Findings.loss_tangent``, the median loss tangent over its
  frequencies) and the loss tangent is above
  :data:`DAMPED_LOSS_TANGENT`, a soft object's reason says so: its effort
  depends on the squeeze rate, so close slowly and expect the holding
  effort to relax below the probed one.  Category, closing and
  graspability are the same rules as without it; without spectroscopy
  (loss tangent None) nothing changes.

With a trained model (``model:`` in the rig config, see
:mod:`palpate.perception.classification`) the class and its probability
come from the model and the closing/effort rules stay the same.  The loss
tangent is one more feature (``loss_tangent``) when the probe measured it:
a model trained with it uses it, a model trained without it ignores it, and
a model that needs it on a run without spectroscopy leaves the decision to
the rules (a missing feature).

The findings are assembled in one place (:func:`assemble_findings`) from
a :class:`ForceCurve` (closing-effort pairs, each caller's own) and the
windows' :class:`VisionFindings`.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from palpate.policy.loop.rig import DecisionSettings
from palpate.policy.loop.status import Status

__all__ = ["Findings", "ForceCurve", "VisionFindings", "assemble_findings", "GraspDecision", "decide",
           "CATEGORY_OF_STATUS", "SENSES", "DAMPED_LOSS_TANGENT", "LOSS_TANGENT_FEATURE"]

_log = logging.getLogger(__name__)

CATEGORY_OF_STATUS = {Status.ENOUGH: "soft", Status.RIGID: "rigid", Status.FRAGILE: "fragile"}

#: the senses findings can come from
SENSES = ("vision", "touch")

#: median loss tangent (loss / storage stiffness) above which a soft object is damped, fluid-like: its
#: effort leads the compression by more than atan(0.3) = 17 degrees, its loss part is over 30 % of its
#: storage part.  Rubbers and springy foams stay below about 0.2 over 0.5-5 Hz; pastes, doughs and soft gels
#: lie above; 1 would be the gel point, where the loss equals the storage
DAMPED_LOSS_TANGENT = 0.3

#: the feature name a trained model finds the loss tangent under (present only when it was measured)
LOSS_TANGENT_FEATURE = "loss_tangent"


@dataclass(frozen=True)
class Findings:
    """What the probe established, in the units of the rig.

    Attributes
    ----------
    status : Status
        The probe's final status (``enough``, ``rigid``, ``fragile``, ...).
    reason : str
        Why it ended, in words.
    contact_mm : float or None
        Contact opening (the object's width), mm.
    effort_unit : str
        Unit of every effort below.
    closing_mm : ndarray, shape (m,)
        Closings past contact tried by the grip check and the windows, mm.
    effort : ndarray, shape (m,)
        Peak effort reached at each closing (NaN: not measured).
    safe_closing_mm : float or None
        Largest closing that left no permanent set, mm.
    damage_closing_mm : float or None
        Closing at which damage was first seen, mm (None: none seen).
    statistics : dict
        Visual statistics of the accepted windows (``nu`` and normalized).
    converged : bool
        Whether the statistics were stable across windows.
    snr : float
        SNR of the last accepted window (NaN: none).
    snr_threshold : float
        The ramp's SNR threshold.
    probed_amplitude_mm : float
        Squeeze amplitude of the accepted windows, mm.
    features : dict
        The last accepted window's analysis summary, flattened with dots
        (:func:`palpate.perception.features.flatten_summary`), for a trained model.
    sense : str
        Which sense produced the status: ``vision`` (the camera's flow, the
        probing loop) or ``touch`` (a tactile pad's loads); the reason is
        worded after it.
    loss_tangent : float or None
        Median loss tangent over the spectroscopy phase's frequencies (None:
        no spectroscopy).
    """

    status: Status
    reason: str
    contact_mm: float | None
    effort_unit: str = "N"
    closing_mm: np.ndarray = field(default_factory=lambda: np.zeros(0))
    effort: np.ndarray = field(default_factory=lambda: np.zeros(0))
    safe_closing_mm: float | None = None
    damage_closing_mm: float | None = None
    statistics: Mapping[str, float] = field(default_factory=dict)
    converged: bool = False
    snr: float = math.nan
    snr_threshold: float = 1.0
    probed_amplitude_mm: float = math.nan
    features: Mapping[str, Any] = field(default_factory=dict)
    sense: Literal["vision", "touch"] = "vision"
    loss_tangent: float | None = None

    def __post_init__(self) -> None:
        if self.sense not in SENSES:
            raise ValueError(f"Findings.sense must be one of {SENSES}, got {self.sense!r}")
        object.__setattr__(self, "status", Status(self.status))


@dataclass(frozen=True)
class ForceCurve:
    """The closing-effort pairs a decision reads its closing from.

    Attributes
    ----------
    closing_mm : sequence of float
        Closings past contact, mm.
    effort : sequence of float
        Peak effort at each closing, ``unit`` (NaN: not measured).
    unit : str
    source : str
        Where the pairs come from (``effort``, ``touch``, ``vision windows``, ...).
    safe_closing_mm : float or None
        Largest closing that left no damage, mm (None: not bounded).
    damage_closing_mm : float or None
        Closing after which damage was seen, mm (None: none seen).
    damage_reason : str or None
        What damage was seen, in words.
    """

    closing_mm: Sequence[float]
    effort: Sequence[float]
    unit: str
    source: str
    safe_closing_mm: float | None = None
    damage_closing_mm: float | None = None
    damage_reason: str | None = None


@dataclass(frozen=True)
class VisionFindings:
    """What the probing windows measured (see :meth:`palpate.policy.loop.probe.WindowLoop.vision_findings`).

    Attributes
    ----------
    statistics : dict
        Tracked statistic name -> value (``nu`` and the normalized components).
    converged : bool
    snr : float
        SNR of the last accepted window (NaN: none).
    probed_amplitude_mm : float
        Squeeze amplitude of the accepted windows, mm (NaN: none).
    summary : dict or None
        Perception's summary of the last accepted window.
    """

    statistics: Mapping[str, float] = field(default_factory=dict)
    converged: bool = False
    snr: float = math.nan
    probed_amplitude_mm: float = math.nan
    summary: Mapping[str, Any] | None = None


def assemble_findings(
    status: Status,
    reason: str,
    *,
    contact_mm: float | None,
    curve: ForceCurve,
    vision: VisionFindings | None,
    snr_threshold: float,
    sense: Literal["vision", "touch"] = "vision",
    loss_tangent: float | None = None,
) -> Findings:
    """The one way findings are put together, from a force curve and (optionally) what the windows saw.

    ``loss_tangent`` (the spectroscopy phase's median, None without one) is
    also added to the model's features as :data:`LOSS_TANGENT_FEATURE`.
    """
    from palpate.perception.features import flatten_summary

    seen = vision if vision is not None else VisionFindings()
    features = flatten_summary(seen.summary) if seen.summary is not None else {}
    if loss_tangent is not None:
        features = {**features, LOSS_TANGENT_FEATURE: float(loss_tangent)}
    return Findings(
        status=status,
        reason=reason,
        contact_mm=contact_mm,
        effort_unit=curve.unit,
        closing_mm=np.asarray(curve.closing_mm, float),
        effort=np.asarray(curve.effort, float),
        safe_closing_mm=curve.safe_closing_mm,
        damage_closing_mm=curve.damage_closing_mm,
        statistics=dict(seen.statistics),
        converged=seen.converged,
        snr=seen.snr,
        snr_threshold=snr_threshold,
        probed_amplitude_mm=seen.probed_amplitude_mm,
        features=features,
        sense=sense,
        loss_tangent=None if loss_tangent is None else float(loss_tangent),
    )


@dataclass(frozen=True)
class GraspDecision:
    """A grasp decision; its JSON form is :meth:`to_plain`.

    ``senses`` and ``force_from`` are set by the cooperative schemas (which
    senses probed, where the closing-effort pairs came from) and appear in
    the JSON form only when set; so do ``loss_tangent`` (the spectroscopy
    phase's median) and ``damped`` (it is above :data:`DAMPED_LOSS_TANGENT`).
    """

    graspable: bool
    category: str
    object_class: str | None
    closing_past_contact_mm: float | None
    lift_effort: float | None
    effort_unit: str
    confidence: float
    reason: str
    source: str
    senses: tuple[str, ...] | None = None
    force_from: str | None = None
    loss_tangent: float | None = None
    damped: bool | None = None

    def to_plain(self) -> dict[str, Any]:
        """The JSON form for output and run records (``object_class`` as ``class``, confidence rounded)."""
        out = {
            "graspable": self.graspable,
            "category": self.category,
            "class": self.object_class,
            "closing_past_contact_mm": self.closing_past_contact_mm,
            "lift_effort": self.lift_effort,
            "effort_unit": self.effort_unit,
            "confidence": round(self.confidence, 3),
            "reason": self.reason,
            "source": self.source,
        }
        if self.senses is not None:
            out["senses"] = list(self.senses)
        if self.force_from is not None:
            out["force_from"] = self.force_from
        if self.loss_tangent is not None:
            out["loss_tangent"] = self.loss_tangent
            out["damped"] = self.damped
        return out


def _effort_curve(findings: Findings) -> tuple[np.ndarray, np.ndarray]:
    """Closing-effort pairs sorted by closing, finite efforts only, with (0, 0) prepended."""
    closing = np.asarray(findings.closing_mm, dtype=float)
    effort = np.asarray(findings.effort, dtype=float)
    keep = np.isfinite(closing) & np.isfinite(effort)
    order = np.argsort(closing[keep], kind="stable")
    x = np.concatenate([[0.0], closing[keep][order]])
    y = np.concatenate([[0.0], np.maximum.accumulate(effort[keep][order]) if keep.any() else []])
    return x, y


def _closing_for_effort(x: np.ndarray, y: np.ndarray, target: float) -> float | None:
    """Smallest closing at which the (monotone) effort curve reaches ``target``; None beyond the data."""
    if y.size < 2 or y[-1] < target:
        return None
    i = int(np.argmax(y >= target))
    if i == 0:
        return 0.0
    x0, x1, y0, y1 = x[i - 1], x[i], y[i - 1], y[i]
    return float(x0 + (x1 - x0) * (target - y0) / (y1 - y0)) if y1 > y0 else float(x1)


def _effort_at(x: np.ndarray, y: np.ndarray, closing: float) -> float:
    if y.size < 2:
        return math.nan
    return float(np.interp(closing, x, y))


def _confidence(findings: Findings, category: str) -> float:
    """Rules' confidence, 0..1 (see the module docstring)."""
    sensed = bool(np.isfinite(np.asarray(findings.effort, float)).any())
    if category == "soft":
        snr = min(1.0, findings.snr / (2.0 * findings.snr_threshold)) if math.isfinite(findings.snr) else 0.0
        return float(np.mean([snr, 1.0 if findings.converged else 0.5, 1.0 if sensed else 0.5]))
    if category == "rigid":
        return 0.9 if sensed else 0.6  # effort rising without visible motion confirms the stiffness
    return 1.0 if findings.damage_closing_mm is not None else 0.8  # damage was measured, not inferred


def _classify(model: Any, features: Mapping[str, Any]) -> tuple[str, float] | None:
    """The model's class and probability, or None (rules decide) when a feature is missing."""
    from palpate.perception.classification import predict
    from palpate.perception.errors import InputError
    from palpate.perception.features import feature_vector

    names: Sequence[str] = model.feature_names
    try:
        row = feature_vector(features, names)
        if not np.isfinite(row).all():
            raise InputError(f"features not finite: {dict(zip(names, row.tolist()))}")
        result = predict(model, row[None, :], names)
    except InputError as exc:
        _log.warning("model not used (%s): rules decide", exc)
        return None
    best = int(np.argmax(result.probabilities[0]))
    return result.labels[0], float(result.probabilities[0, best])


def _what_was_sensed(findings: Findings, category: str) -> str:
    """The first words of a soft or rigid reason, after the sense that found it."""
    if findings.sense == "touch":
        if category == "rigid":
            return "rigid: the tactile pad felt the load rise steeply with little closing"
        return "soft: the tactile pad felt the load rise gradually with closing"
    if category == "rigid":
        return "rigid: no visible deformation at the largest amplitude and gain"
    nu = findings.statistics.get("nu", math.nan)
    return f"soft: deformation measured (nu {nu:.2f})" if math.isfinite(nu) else "soft: deformation seen (nu not measured)"


def _damped(loss_tangent: float | None) -> bool | None:
    """Whether a measured loss tangent says damped, fluid-like (None: not measured)."""
    if loss_tangent is None or not math.isfinite(loss_tangent):
        return None
    return bool(loss_tangent > DAMPED_LOSS_TANGENT)


def decide(findings: Findings, settings: DecisionSettings, *, model: Any = None) -> GraspDecision:
    """Turn the probe's findings into a grasp decision.

    Parameters
    ----------
    findings : Findings
    settings : DecisionSettings
        Lift effort (in ``findings.effort_unit``), closing caps and margins.
    model : LinearModel, optional
        A trained classifier; its class and probability are reported.

    Returns
    -------
    GraspDecision
    """
    unit = findings.effort_unit
    category = CATEGORY_OF_STATUS.get(findings.status)
    if category is None or findings.contact_mm is None:
        return GraspDecision(
            graspable=False, category="unknown", object_class=None, closing_past_contact_mm=None,
            lift_effort=None, effort_unit=unit, confidence=0.0,
            reason=f"probe ended with status {findings.status} ({findings.reason}): no grasp advised",
            source="rules",
        )
    x, y = _effort_curve(findings)
    sensed = y.size > 1
    cap = settings.max_closing_fraction * findings.contact_mm
    if findings.safe_closing_mm is not None:
        cap = min(cap, findings.safe_closing_mm)
    lift = settings.lift_effort
    if category == "fragile":
        safe = findings.safe_closing_mm or 0.0
        closing = settings.fragile_margin * safe
        effort = _effort_at(x, y, closing) if sensed else math.nan
        graspable = sensed and effort >= lift
        where = (
            f"damage first seen at {findings.damage_closing_mm:.2f} mm past contact"
            if findings.damage_closing_mm is not None else "damage seen"
        )
        reason = (
            f"fragile: {where}; the largest harmless closing was {safe:.2f} mm, so close at most "
            f"{closing:.2f} mm ({effort:.2f} {unit})"
            + ("" if graspable else f", less than the {lift:g} {unit} needed to lift: support it instead of squeezing")
        )
    else:
        needed = _closing_for_effort(x, y, lift) if sensed else None
        if needed is not None and needed <= cap:
            closing, graspable = needed, True
        elif sensed:
            closing, graspable = cap, False
        else:
            closing = settings.rigid_closing_mm if category == "rigid" else findings.probed_amplitude_mm
            closing, graspable = min(closing, cap), True
        effort = lift if graspable and sensed else (_effort_at(x, y, closing) if sensed else math.nan)
        reason = _what_was_sensed(findings, category)
        if graspable and sensed:
            reason += f"; {lift:g} {unit} for lifting is reached {closing:.2f} mm past contact"
        elif graspable:
            reason += f"; no effort sensing: close {closing:.2f} mm past contact"
        else:
            reason += (
                f"; {cap:.2f} mm past contact (the most allowed or proved harmless) gives only "
                f"{effort:.2f} {unit} of the {lift:g} {unit} needed to lift"
            )
    damped = _damped(findings.loss_tangent)
    if damped and category == "soft":
        reason += (f"; damped, fluid-like: median loss tangent {findings.loss_tangent:.2f} (above "
                   f"{DAMPED_LOSS_TANGENT:g}): its effort depends on the squeeze rate, so close slowly and expect "
                   "the holding effort to relax below the probed one")
    object_class, confidence, source = None, _confidence(findings, category), "rules"
    if model is not None:
        classified = _classify(model, findings.features)
        if classified is not None:
            object_class, confidence = classified
            source = "model"
            reason += f"; the model says {object_class} (p={confidence:.2f})"
    return GraspDecision(
        graspable=bool(graspable),
        category=category,
        object_class=object_class,
        closing_past_contact_mm=float(closing),
        lift_effort=None if not math.isfinite(effort) else float(effort),
        effort_unit=unit,
        confidence=confidence,
        reason=reason,
        source=source,
        loss_tangent=findings.loss_tangent,
        damped=damped,
    )
