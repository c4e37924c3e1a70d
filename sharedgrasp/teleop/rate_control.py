"""Rate control: a desk device's velocity command integrated into a hand pose, and wall-clock pacing.

A keyboard or a SpaceMouse does not report where the hand is, only how it should move. Such a
device keeps a virtual controller pose in the tracker frame and moves it by a twist given along
the *robot base* axes (x forward, y left, z up, as the operator sees the robot from its head
camera), so "forward" on the device is forward for the robot whatever the tracker calibration.
The pose it reports then enters the same Kalman filter and motion mapping (eq. 2-3) as a VR
controller's.

A person drives in real time: :class:`WallClock` makes a device's ``read(t_s)`` wait until
``t_s`` seconds of wall-clock time have passed since its first read, so the simulation runs no
faster than the person (it never sleeps when the loop is late).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from sharedgrasp.errors import ConfigError, InputError
from sharedgrasp.messages import DeviceSample


@dataclass(frozen=True)
class RateLimits:
    """Speeds at full deflection (a held key, a SpaceMouse pushed to its stop).

    ``linear_m_s`` 0.15 m/s and ``angular_rad_s`` 0.8 rad/s are about a third of a relaxed human
    reach's peak speed (Flash & Hogan 1985 report 0.5-1 m/s peaks): slow enough to place a bottle
    at a keyboard's on/off resolution.
    """

    linear_m_s: float = 0.15
    angular_rad_s: float = 0.8

    def validate(self) -> None:
        for name in ("linear_m_s", "angular_rad_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a positive finite speed, got {value!r}")


class RateControlledPose:
    """A controller pose in the tracker frame moved by twists along the robot base axes.

    Parameters
    ----------
    p_tracker_controller : array, shape (3,)
        Start position [m], tracker frame.
    q_tracker_controller : array, shape (4,)
        Start orientation, unit quaternion (x, y, z, w), tracker frame.
    R_base_tracker : array, shape (3, 3)
        Tracker axes in the robot base frame (the motion mapping's calibration).
    limits : RateLimits
        Speeds a unit command maps to.
    """

    def __init__(
        self,
        p_tracker_controller: np.ndarray,
        q_tracker_controller: np.ndarray,
        R_base_tracker: np.ndarray,
        limits: RateLimits | None = None,
    ):
        self.limits = limits or RateLimits()
        self.limits.validate()
        self.p_tracker_controller = np.array(p_tracker_controller, dtype=float).reshape(3)
        self._R_tracker_controller = Rotation.from_quat(np.asarray(q_tracker_controller, dtype=float))
        self.R_tracker_base = np.asarray(R_base_tracker, dtype=float).reshape(3, 3).T
        self._t_last_s: float | None = None

    @property
    def q_tracker_controller(self) -> np.ndarray:
        return self._R_tracker_controller.as_quat()

    def step(self, v_base_unit: np.ndarray, w_base_unit: np.ndarray, dt_s: float) -> None:
        """Move by a command held for ``dt_s`` [s].

        ``v_base_unit`` and ``w_base_unit`` (3,) are the linear and angular command along the base
        axes, each component in [-1, 1] of full speed (larger values are clipped). The rotation
        turns the controller about base-frame axes through its own origin.
        """
        v = np.clip(np.asarray(v_base_unit, dtype=float).reshape(3), -1.0, 1.0)
        w = np.clip(np.asarray(w_base_unit, dtype=float).reshape(3), -1.0, 1.0)
        if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w)) and math.isfinite(dt_s) and dt_s >= 0):
            raise InputError(f"rate command must be finite with dt_s >= 0, got v={v}, w={w}, dt_s={dt_s}")
        self.p_tracker_controller = self.p_tracker_controller + self.R_tracker_base @ (
            v * self.limits.linear_m_s * dt_s
        )
        rotvec_tracker = self.R_tracker_base @ (w * self.limits.angular_rad_s * dt_s)
        self._R_tracker_controller = Rotation.from_rotvec(rotvec_tracker) * self._R_tracker_controller

    def advance_to(self, t_s: float, v_base_unit: np.ndarray, w_base_unit: np.ndarray) -> None:
        """Move by a command held since the previous call (nothing on the first call)."""
        dt_s = 0.0 if self._t_last_s is None else max(0.0, t_s - self._t_last_s)
        self._t_last_s = t_s
        self.step(v_base_unit, w_base_unit, dt_s)

    def sample(self, t_s: float, **buttons) -> DeviceSample:
        """The current pose as a device sample at ``t_s``, with ``buttons`` (trigger, select, ...)."""
        return DeviceSample(
            t_s=t_s,
            p_tracker_controller=self.p_tracker_controller,
            q_tracker_controller=self.q_tracker_controller,
            **buttons,
        )


class WallClock:
    """Paces reads to wall-clock time: :meth:`wait_until` sleeps until ``t_s`` has passed since
    the first call. ``late_s`` is how far behind the loop was at the latest call (0 when on time)."""

    def __init__(
        self, now: Callable[[], float] = time.perf_counter, sleep: Callable[[float], None] = time.sleep
    ):
        self._now, self._sleep = now, sleep
        self._start: float | None = None
        self.late_s = 0.0

    def wait_until(self, t_s: float) -> None:
        if self._start is None:
            self._start = self._now() - t_s
        ahead_s = self._start + t_s - self._now()
        if ahead_s > 0:
            self._sleep(ahead_s)
        self.late_s = max(0.0, -ahead_s)
