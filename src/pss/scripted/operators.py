"""Six operator profiles, like RoboMimic's MH data: two better, two okay, two worse.

Each profile changes *how* a scripted expert executes the same plan: speed (gain and maximum
command), correlated action noise (an Ornstein-Uhlenbeck process on the motion commands),
hesitation pauses, grasp-point error, approach height, and an occasional deliberate regrasp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Operator:
    name: str
    skill: str
    """'better', 'okay' or 'worse' (RoboMimic's MH proficiency groups)."""
    gain: float
    """Fraction of the remaining position error the operator tries to close per step."""
    max_speed: float
    """Largest motion command (fraction of the controller's full-scale input)."""
    noise: float
    """Standard deviation of the stationary OU noise added to motion commands."""
    noise_corr: float
    """OU correlation per step (0 = white noise)."""
    pause_prob: float
    """Probability per step of starting a hesitation pause."""
    pause_len: tuple[int, int]
    """Pause length range in steps (inclusive, exclusive)."""
    grasp_offset: float
    """Standard deviation (m) of the grasp-point error in the horizontal plane."""
    approach_height: float
    """Height (m) above the object from which the operator descends."""
    regrasp_prob: float
    """Probability per episode of releasing the object once after grasping and regrasping."""
    tolerance: float = 1.0
    """Multiplier on the phase tolerances (sloppier operators move on earlier)."""


OPERATORS: tuple[Operator, ...] = (
    Operator("better_1", "better", 0.9, 1.0, 0.03, 0.6, 0.00, (0, 1), 0.003, 0.05, 0.00),
    Operator("better_2", "better", 0.8, 1.0, 0.05, 0.7, 0.01, (2, 4), 0.005, 0.07, 0.05),
    Operator("okay_1", "okay", 0.7, 0.9, 0.10, 0.8, 0.02, (2, 6), 0.008, 0.08, 0.10, 1.3),
    Operator("okay_2", "okay", 0.65, 0.85, 0.12, 0.8, 0.03, (3, 8), 0.010, 0.10, 0.15, 1.3),
    Operator("worse_1", "worse", 0.55, 0.8, 0.18, 0.85, 0.04, (3, 10), 0.014, 0.12, 0.25, 1.6),
    Operator("worse_2", "worse", 0.5, 0.75, 0.22, 0.9, 0.05, (4, 12), 0.016, 0.12, 0.30, 1.6),
)


def operator(name: str) -> Operator:
    for op in OPERATORS:
        if op.name == name:
            return op
    raise KeyError(f"unknown operator '{name}'; known: {[o.name for o in OPERATORS]}")


class OUNoise:
    """Stationary Ornstein-Uhlenbeck noise: ``n' = rho n + sqrt(1 - rho^2) sigma xi``."""

    def __init__(self, dim: int, sigma: float, rho: float, rng: np.random.Generator) -> None:
        self.sigma, self.rho, self.rng = sigma, rho, rng
        self.state = rng.normal(0.0, sigma, dim) if sigma > 0 else np.zeros(dim)

    def __call__(self) -> np.ndarray:
        if self.sigma <= 0:
            return self.state
        xi = self.rng.normal(0.0, 1.0, self.state.shape)
        self.state = self.rho * self.state + np.sqrt(1 - self.rho**2) * self.sigma * xi
        return self.state


class Hesitation:
    """Pauses: with probability ``p`` per step, the operator stops moving for a few steps."""

    def __init__(self, op: Operator, rng: np.random.Generator) -> None:
        self.op, self.rng, self.left = op, rng, 0

    def __call__(self) -> bool:
        if self.left > 0:
            self.left -= 1
            return True
        lo, hi = self.op.pause_len
        if hi > lo and self.rng.random() < self.op.pause_prob:
            self.left = int(self.rng.integers(lo, hi)) - 1
            return True
        return False
