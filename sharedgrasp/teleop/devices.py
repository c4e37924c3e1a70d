"""Input devices: what a VR controller reports, the device protocol and sample validation.

Frames: ``tracker`` is the tracking system's world frame (for an HTC Vive, the SteamVR
"standing" frame: y up, -z forward); ``controller`` is the hand-held controller's own frame.
A pose is a position ``p_tracker_controller`` [m], shape (3,), and a unit quaternion
``q_tracker_controller``, shape (4,), in scipy/pybullet order (x, y, z, w).

A real device can send NaN or inf coordinates, a non-unit quaternion, a trigger outside
[0, 1] or a lost-tracking flag. :func:`validate_sample` turns each of these into an explicit,
flagged sample (``tracking_valid=False`` or ``buttons_valid=False`` with a reason); it never
lets such a value through silently and never raises for data a device may legitimately send.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from sharedgrasp.errors import ConfigError
from sharedgrasp.geometry import QUAT_NORM_TOL
from sharedgrasp.messages import DeviceSample


@dataclass(frozen=True)
class ViveTrackingSpec:
    """What the tracking hardware delivers; shared by the filter's sensor model and the simulator.

    Sources
    -------
    - ``rate_hz``: the HTC Vive / Vive Pro controllers report poses at 90 Hz (the display
      refresh), as used by Niehorster, Li & Lappe, i-Perception 8(3), 2017.
    - ``latency_s``: end-to-end system latency 22 ms, Niehorster et al. 2017 (abstract; verified).
    - ``position_noise_m``: per-axis white-noise SD of a static controller. Niehorster et al. 2017
      report sub-millimetre precision; 0.3-1 mm per axis is the range collected for this project
      from Niehorster et al. 2017, Borges et al. 2018 and Bauer et al., Sensors 21:1622, 2021
      (Bauer: "reproducibility within a few millimetres"). The exact per-axis figure was not
      verified against the papers' tables; 0.5 mm, inside the range, is used.
    - ``orientation_noise_rad``: per-axis SD of the orientation, 0.01-0.05 deg in the same
      sources (not verified against the tables); midpoint 0.03 deg.
    """

    rate_hz: float = 90.0
    latency_s: float = 0.022
    position_noise_m: float = 0.5e-3
    orientation_noise_rad: float = math.radians(0.03)

    def validate(self) -> None:
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError(f"tracker.rate_hz must be positive, got {self.rate_hz!r}")
        for name in ("latency_s", "position_noise_m", "orientation_noise_rad"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"tracker.{name} must be a finite value >= 0, got {value!r}")

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz


VIVE = ViveTrackingSpec()


@runtime_checkable
class InputDevice(Protocol):
    """Anything that delivers controller samples: a VR driver, the simulated operator, a replay.

    ``read(t_s)`` returns the latest sample available at time ``t_s`` [s] (the device may run at
    its own rate, so consecutive reads can return the same sample). Times passed to ``read`` must
    not decrease. ``done`` is True once the operator has finished (the simulated operator after
    its last goal, a replay after its last sample, a person on the finish key); the session then
    stops (after letting released objects settle) instead of running to its time limit.
    """

    @property
    def done(self) -> bool: ...

    def read(self, t_s: float) -> DeviceSample: ...

    def close(self) -> None: ...


def pose_problem(p: np.ndarray, q: np.ndarray, what: str = "controller") -> str | None:
    """Why a (position, quaternion) pair is unusable, or None if it is fine.

    Parameters
    ----------
    p : ndarray, shape (3,)
        Position [m].
    q : ndarray, shape (4,)
        Quaternion (x, y, z, w); its norm must be within :data:`QUAT_NORM_TOL` of 1.
    """
    p_list, q_list = np.asarray(p, dtype=float).tolist(), np.asarray(q, dtype=float).tolist()
    if not all(map(math.isfinite, p_list)):
        return f"{what} position is not finite: {p_list}"
    if not all(map(math.isfinite, q_list)):
        return f"{what} quaternion is not finite: {q_list}"
    norm = math.sqrt(sum(v * v for v in q_list))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        return f"{what} quaternion has norm {norm:.6g}, expected 1 within {QUAT_NORM_TOL:g}"
    return None


def validate_sample(sample: DeviceSample) -> DeviceSample:
    """Check a raw device sample and return it flagged (never silently corrected beyond round-off).

    - A non-finite position, a non-finite or non-unit quaternion: ``tracking_valid=False`` with
      the reason (the pose values are kept for the log, a consumer must not use them).
    - A quaternion within :data:`QUAT_NORM_TOL` of unit norm is renormalised.
    - A non-finite trigger or trackpad value: replaced by the released state,
      ``buttons_valid=False`` with the reason. A finite trigger outside [0, 1] is clipped
      (analogue travel beyond the calibrated range) and noted in the reason.
    - The same checks apply to the HMD pose; a bad HMD pose is dropped (set to None) and noted.
    """
    reasons: list[str] = []
    changes: dict[str, object] = {}
    problem = pose_problem(sample.p_tracker_controller, sample.q_tracker_controller)
    if problem is not None:
        changes["tracking_valid"] = False
        reasons.append(problem)
    elif sample.tracking_valid:
        q = sample.q_tracker_controller
        norm = math.sqrt(float(q @ q))
        if norm != 1.0:
            changes["q_tracker_controller"] = q / norm
    if sample.p_tracker_hmd is not None:
        hmd_problem = pose_problem(sample.p_tracker_hmd, sample.q_tracker_hmd, "hmd")
        if hmd_problem is not None:
            changes["p_tracker_hmd"] = None
            changes["q_tracker_hmd"] = None
            reasons.append(hmd_problem + " (hmd pose dropped)")
    if not math.isfinite(sample.trigger) or not all(math.isfinite(v) for v in sample.trackpad):
        changes.update(trigger=0.0, trackpad=(0.0, 0.0), trackpad_pressed=False, buttons_valid=False)
        reasons.append(f"button values not finite: trigger={sample.trigger}, trackpad={sample.trackpad}")
    elif not 0.0 <= sample.trigger <= 1.0:
        changes["trigger"] = min(max(sample.trigger, 0.0), 1.0)
        reasons.append(f"trigger {sample.trigger:.6g} outside [0, 1], clipped")
    if reasons:
        previous = [sample.invalid_reason] if sample.invalid_reason else []
        changes["invalid_reason"] = "; ".join(previous + reasons)
    return sample.replace(**changes) if changes else sample
