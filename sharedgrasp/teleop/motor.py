"""Building blocks of the operator's movements: minimum-jerk sub-movements, Fitts durations,
perpendicular axes."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sharedgrasp.geometry import quat_exp, quat_mul
from sharedgrasp.profiles import minimum_jerk


def fitts_duration_s(distance: float, width: float, throughput_bit_s: float) -> float:
    """Movement time ``log2(D / W + 1) / TP`` [s] (ISO 9241-9 throughput form, no intercept)."""
    return math.log2(distance / width + 1.0) / throughput_bit_s


@dataclass(frozen=True)
class Submovement:
    """A minimum-jerk hand movement from (p0, q0) at t0 to (p1, q1) at t0 + duration."""

    t0: float
    duration: float
    p0: np.ndarray
    p1: np.ndarray
    q0: np.ndarray
    rotvec: np.ndarray  # rotation from q0 to q1 in the tracker frame: q1 = exp(rotvec) q0

    def pose(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        frac, _ = minimum_jerk((t - self.t0) / self.duration)
        p = self.p0 + float(frac) * (self.p1 - self.p0)
        q = quat_mul(quat_exp(float(frac) * self.rotvec), self.q0)
        return p, q / np.linalg.norm(q)


def perpendiculars(u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors completing ``u`` to an orthonormal basis."""
    a = np.array([1.0, 0.0, 0.0]) if abs(u[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    n1 = np.cross(u, a)
    n1 /= np.linalg.norm(n1)
    return n1, np.cross(u, n1)
