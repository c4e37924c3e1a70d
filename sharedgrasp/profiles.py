"""Time-scaling profiles shared by the simulated operator and the robot's automatic motions."""

from __future__ import annotations

import numpy as np


def minimum_jerk(s: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """Minimum-jerk profile (Flash & Hogan, J Neurosci 1985) at normalised time ``s`` in [0, 1].

    Returns the fraction of the distance covered, ``10 s^3 - 15 s^4 + 6 s^5``, and its
    derivative with respect to s, ``30 s^2 - 60 s^3 + 30 s^4`` (peak 1.875 at s = 0.5).
    """
    s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    return s**3 * (10.0 - 15.0 * s + 6.0 * s * s), 30.0 * s * s * (1.0 - s) ** 2


def minimum_jerk_fraction(tau: float) -> float:
    """Fraction of a minimum-jerk move covered at normalised time ``tau`` (clipped to [0, 1])."""
    return float(minimum_jerk(tau)[0])
