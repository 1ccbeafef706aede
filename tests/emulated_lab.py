"""Things a person brings to a calibration, for tests on the emulated Dynamixel gripper.

A spring or force gauge of known stiffness and a weight on a string, put
between the jaws (the emulator's world), and an operator who answers
``palpate calibrate``'s questions from the emulator's truth, as a person
with calipers and a force gauge would.
"""

from __future__ import annotations

import math

from palpate.mocks.dynamixel_emulator import DynamixelEmulator
from palpate.policy.loop.calibration import STANDARD_GRAVITY, Question


class _BetweenJaws:
    """Something the operator puts between the jaws (the emulator's world): absent until they say it is there."""

    def __init__(self, rest_width_mm: float) -> None:
        self.rest_width_mm = rest_width_mm
        self.present = False
        self.opening_mm = math.nan

    def push_n(self, compression_mm: float) -> float:
        """Force on the jaws when closed ``compression_mm`` past ``rest_width_mm``, N (present, compressed)."""
        raise NotImplementedError

    def elastic_force_n(self, compression_mm: float) -> float:
        return self.push_n(compression_mm) if self.present and compression_mm > 0 else 0.0

    def update(self, jaw_opening_mm: float, t: float) -> None:
        self.opening_mm = jaw_opening_mm

    def force_n(self) -> float:
        return 0.0 if math.isnan(self.opening_mm) else self.elastic_force_n(self.rest_width_mm - self.opening_mm)


class SpringBetweenJaws(_BetweenJaws):
    """A linear spring (or a force gauge) of known stiffness that the operator puts between the jaws."""

    def __init__(self, rest_width_mm: float, n_per_mm: float) -> None:
        super().__init__(rest_width_mm)
        self.n_per_mm = n_per_mm

    def push_n(self, compression_mm: float) -> float:
        return self.n_per_mm * compression_mm


class WeightOnAString(_BetweenJaws):
    """A weight hung from the jaws over a pulley: closing past ``rest_width_mm`` lifts it (a constant force)."""

    def __init__(self, rest_width_mm: float, kg: float) -> None:
        super().__init__(rest_width_mm)
        self.kg = kg

    def push_n(self, compression_mm: float) -> float:
        return self.kg * STANDARD_GRAVITY


class Operator:
    """Answers like a person with calipers and a force gauge: from the emulator's truth, when asked."""

    def __init__(self, emu: DynamixelEmulator, spring: SpringBetweenJaws, *, reference: str = "gauge",
                 currents: str = "100, 250", hand: bool = False) -> None:
        self.emu, self.spring, self.reference, self.currents, self.hand = emu, spring, reference, currents, hand
        self.asked: list[str] = []

    def __call__(self, question: Question) -> str:
        self.asked.append(question.key)
        truth = self.emu.mechanics
        if question.key == "closed_ready" and self.hand:
            self.emu.move_by_hand(opening_mm=truth.closed_mm - 5.0)  # pushed onto the stop
        elif question.key == "open_ready" and self.hand:
            self.emu.move_by_hand(opening_mm=truth.open_mm + 5.0)
        elif question.key in ("closed_mm", "open_mm", "point_mm"):
            return f"{self.emu.true_opening_mm():.2f}"  # calipers read to 0.01 mm
        elif question.key == "reference":
            return self.reference
        elif question.key == "weight_kg":
            return f"{self.spring.kg:g}"
        elif question.key == "spring_n_per_mm":
            return f"{self.spring.n_per_mm:g}"
        elif question.key == "effort_currents_ma":
            return self.currents
        elif question.key == "reference_ready":
            self.spring.present = True
        elif question.key == "gauge_n":
            return f"{self.spring.force_n():.2f}"
        elif question.key == "spring_compression_mm":
            return f"{self.spring.rest_width_mm - self.emu.true_opening_mm():.2f}"
        return ""
