"""Kalman filtering of the controller pose: prediction through dropouts, gating, re-initialisation.

Model
-----
Position: constant velocity (state ``[p, v]``, 6-D) with discrete white-noise acceleration
(the "DWNA" model, Bar-Shalom, Li & Kirubarajan, *Estimation with Applications to Tracking and
Navigation*, Wiley 2001, ch. 6), run by :class:`filterpy.kalman.KalmanFilter`. Constant
velocity rather than constant acceleration because (i) the measurement is sub-millimetre at
90 Hz, so the position is observed far better than any acceleration state could be estimated
(a constant-acceleration model mostly adds noise to the velocity), and (ii) when coasting
through dropouts a constant-acceleration prediction diverges quadratically in time, a
constant-velocity one only linearly. The acceleration noise follows Bar-Shalom's rule of thumb
for the DWNA model, ``0.5 a_max <= sigma_a <= a_max`` (recalled from the book, not re-checked
against its text), with ``a_max`` the peak acceleration of a
natural reach: a minimum-jerk reach (Flash & Hogan, J Neurosci 1985) of D = 0.4 m in
T = 0.8 s peaks at ``5.77 D / T^2 = 3.6 m/s^2``; sigma_a = 2.5 m/s^2 lies in that range.

Orientation: an error-state (multiplicative) filter. The orientation estimate is a unit
quaternion ``q_ref``; the Kalman state is ``[phi, omega]``: ``phi`` the rotation vector of the
error relative to ``q_ref`` (left, tracker-frame perturbation, ``q = exp(phi) * q_ref``) and
``omega`` the angular velocity in the tracker frame [rad/s], with the same DWNA model. Each
prediction rotates ``q_ref`` by ``exp(omega dt)`` and resets ``phi`` to 0; each measurement
``z = log(q_meas * q_ref^-1)`` is the small rotation from the prediction to the measured
orientation (any quaternion sign of the measurement gives the same ``z``), and after the
update ``q_ref <- exp(phi) * q_ref`` and ``phi <- 0`` again. The covariance is carried through
the reset unchanged (its Jacobian is ``I - [phi]x / 2`` with ``|phi|`` around 1e-3 rad). The
output quaternion is renormalised and kept sign-continuous (its dot product with the previous
output is never negative). The angular-acceleration noise uses the same rule: a 90 deg wrist
rotation in 0.8 s by a minimum-jerk profile peaks at 14 rad/s^2; sigma = 10 rad/s^2.

Both parts run in one filterpy filter over ``[p, v, phi, omega]`` (12,) measuring ``[p, phi]``
(6,); F, Q and R are block-diagonal, so the two blocks stay exactly independent and each is
gated on its own 3x3 innovation covariance.

Measurement noise: the HTC Vive's, see :class:`~sharedgrasp.teleop.devices.ViveTrackingSpec`
(Niehorster, Li & Lappe, i-Perception 2017), at 90 Hz.

Design choices (not from a source): ``max_coast_s = 0.15`` s, because a constant-velocity
extrapolation of a hand at the reach's peak acceleration (3.6 m/s^2) is off by
``0.5 a t^2 = 4 cm`` after 0.15 s, beyond which holding is safer than guessing;
``reinit_after_rejections = 5`` (56 ms), because five consecutive independent outliers at a
0.1 % gate are practically impossible, while a real offset produces exactly that.

Behaviour on bad data (every case sets ``status`` and ``reason`` in the output)
---------------------------------------------------------------------------
- Invalid samples (tracking lost, NaN/inf, non-unit quaternion; see
  :func:`~sharedgrasp.teleop.devices.validate_sample`): the filter predicts (``COASTING``) and
  reports ``coast_s``, the time since the last accepted measurement.
- Outliers: a measurement whose squared Mahalanobis distance exceeds the chi-square quantile
  ``chi2.ppf(gate_probability, 3)`` in position or in orientation is rejected (``REJECTED``)
  and the filter predicts; with ``gate_probability = 0.999`` the threshold is 16.27, so one in
  a thousand good samples is discarded (the validation gate of Bar-Shalom et al. 2001).
- ``coast_s > max_coast_s``: the filter stops extrapolating and holds the pose it had reached,
  velocities zero, ``status = LOST``, ``tracking_lost = True``. A gap between two samples longer
  than ``max_coast_s`` (a device that stopped sending) counts as such a loss: the filter never
  extrapolates across it.
- Re-acquisition with an offset: a Vive that regains tracking often reports the same hand
  shifted by millimetres to centimetres (Niehorster et al. 2017). The filter does not smear such
  a jump over seconds: (a) after ``LOST``, the first valid sample re-initialises the state on
  the measurement at once; (b) a jump that exceeds the gate while still coasting produces
  ``reinit_after_rejections`` consecutive rejections (default 5, 56 ms at 90 Hz), after which
  the filter re-initialises on the newest measurement with the velocity of the rejected run. In
  both cases ``status = REINITIALISED`` and ``offset_jump_m`` holds the step (measurement minus
  the held or predicted position), so the consumer can re-anchor the motion mapping
  (:meth:`~sharedgrasp.teleop.mapping.MotionMapper.anchor`) and keep the command continuous;
  :class:`~sharedgrasp.teleop.mapping.FilteredHandMapper` does exactly that.
- Repeated time stamp (a device polled faster than it samples): the previous output is
  returned unchanged. Decreasing time stamp: the sample is ignored, flagged ``REJECTED``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from scipy.stats import chi2

from sharedgrasp.errors import ConfigError
from sharedgrasp.geometry import quat_conj, quat_exp, quat_log, quat_mul
from sharedgrasp.messages import DeviceSample, FilteredPose, FilterStatus
from sharedgrasp.teleop.devices import VIVE, validate_sample


@dataclass(frozen=True)
class PoseFilterConfig:
    """Parameters of :class:`KalmanPoseFilter` (units in the names; sources in the module docstring)."""

    rate_hz: float = VIVE.rate_hz
    position_noise_m: float = VIVE.position_noise_m
    orientation_noise_rad: float = VIVE.orientation_noise_rad
    accel_noise_m_s2: float = 2.5
    angular_accel_noise_rad_s2: float = 10.0
    gate_probability: float = 0.999
    max_coast_s: float = 0.15
    reinit_after_rejections: int = 5
    initial_velocity_sd_m_s: float = 0.5
    initial_angular_velocity_sd_rad_s: float = 2.0

    def validate(self) -> None:
        positive = (
            "rate_hz",
            "position_noise_m",
            "orientation_noise_rad",
            "accel_noise_m_s2",
            "angular_accel_noise_rad_s2",
            "max_coast_s",
            "initial_velocity_sd_m_s",
            "initial_angular_velocity_sd_rad_s",
        )
        for name in positive:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a positive finite number, got {value!r}")
        if not 0.5 < self.gate_probability < 1.0:
            raise ConfigError(f"gate_probability must lie in (0.5, 1), got {self.gate_probability!r}")
        if self.reinit_after_rejections < 1:
            raise ConfigError(f"reinit_after_rejections must be >= 1, got {self.reinit_after_rejections!r}")


class KalmanPoseFilter:
    """Filters controller samples into a smooth pose with velocity and an explicit status.

    See the module docstring for the model and the behaviour on bad data.

    Parameters
    ----------
    config : PoseFilterConfig
    """

    def __init__(self, config: PoseFilterConfig | None = None):
        self.config = config or PoseFilterConfig()
        self.config.validate()
        self._gate = float(chi2.ppf(self.config.gate_probability, 3))
        # One filterpy filter over [p, v, phi, omega] (12,), measuring [p, phi] (6,). F, Q and R are
        # block-diagonal, so the position and orientation blocks stay exactly independent.
        self._kf = KalmanFilter(dim_x=12, dim_z=6)
        self._kf.H = np.zeros((6, 12))
        self._kf.H[:3, :3] = np.eye(3)
        self._kf.H[3:, 6:9] = np.eye(3)
        self._kf.R = np.diag(
            [self.config.position_noise_m**2] * 3 + [self.config.orientation_noise_rad**2] * 3
        )
        self._models: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._q_ref = np.array([0.0, 0.0, 0.0, 1.0])
        self._q_out_prev: np.ndarray | None = None
        self._initialised = False
        self._t_last: float | None = None
        self._coast_s = 0.0
        self._lost = False
        self._rejected_run: list[tuple[float, np.ndarray]] = []
        self._last: FilteredPose | None = None

    @property
    def gate_threshold(self) -> float:
        """The chi-square gate on the squared Mahalanobis distance (3 degrees of freedom)."""
        return self._gate

    def _model(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """F and Q for a time step dt [s] (cached: dt is nearly always 1/rate)."""
        key = round(dt, 9)
        model = self._models.get(key)
        if model is None:
            F = np.eye(12)
            F[:3, 3:6] = F[6:9, 9:12] = np.eye(3) * dt
            # DWNA process noise per block, ordered [x y z vx vy vz] (order_by_dim=False).
            cfg = self.config
            Q = np.zeros((12, 12))
            Q[:6, :6] = Q_discrete_white_noise(
                2, dt, cfg.accel_noise_m_s2**2, block_size=3, order_by_dim=False
            )
            Q[6:, 6:] = Q_discrete_white_noise(
                2, dt, cfg.angular_accel_noise_rad_s2**2, block_size=3, order_by_dim=False
            )
            model = (F, Q)
            if len(self._models) < 64:
                self._models[key] = model
        return model

    # --- public API ----------------------------------------------------------------------

    def reset(self) -> None:
        """Forget everything; the next valid sample initialises the filter."""
        self.__init__(self.config)

    def update(self, sample: DeviceSample) -> FilteredPose:
        """Feed one device sample; return the estimate at ``sample.t_s``."""
        sample = validate_sample(sample)
        if not self._initialised:
            if not sample.tracking_valid:
                return self._emit_uninitialised(sample)
            self._initialise(sample, v=np.zeros(3))
            return self._emit(sample.t_s, FilterStatus.TRACKING)
        assert self._t_last is not None and self._last is not None
        dt = sample.t_s - self._t_last
        if dt == 0.0:
            return self._last
        if dt < 0.0:
            reason = f"time stamp {sample.t_s:.6f} s is before the previous one {self._t_last:.6f} s"
            return self._emit(self._t_last, FilterStatus.REJECTED, reason=reason)
        self._t_last = sample.t_s
        if not self._lost and dt > self.config.max_coast_s:
            # No sample at all for longer than the coast limit: never extrapolate over the gap.
            self._hold()
        if self._lost:
            return self._update_lost(sample, dt)
        self._predict(dt)
        if not sample.tracking_valid:
            return self._coast(dt, FilterStatus.COASTING, sample.invalid_reason or "tracking not valid")
        return self._correct(sample, dt)

    # --- steps ---------------------------------------------------------------------------

    def _initialise(self, sample: DeviceSample, v: np.ndarray) -> None:
        cfg = self.config
        self._kf.x = np.concatenate([sample.p_tracker_controller, v, np.zeros(6)])[:, None]
        self._kf.P = np.diag(
            [cfg.position_noise_m**2] * 3
            + [cfg.initial_velocity_sd_m_s**2] * 3
            + [cfg.orientation_noise_rad**2] * 3
            + [cfg.initial_angular_velocity_sd_rad_s**2] * 3
        )
        self._q_ref = np.array(sample.q_tracker_controller, dtype=float)
        self._initialised = True
        self._t_last = sample.t_s
        self._coast_s = 0.0
        self._lost = False
        self._rejected_run = []

    def _predict(self, dt: float) -> None:
        F, Q = self._model(dt)
        self._kf.predict(F=F, Q=Q)
        self._reset_orientation_error()

    def _reset_orientation_error(self) -> None:
        # Fold the error rotation into the reference: q_ref <- exp(phi) * q_ref, phi <- 0.
        x = self._kf.x
        q = quat_mul(quat_exp(x[6:9, 0]), self._q_ref)
        self._q_ref = q / math.sqrt(float(q @ q))
        x[6:9, 0] = 0.0

    def _correct(self, sample: DeviceSample, dt: float) -> FilteredPose:
        kf = self._kf
        z_p = np.asarray(sample.p_tracker_controller, dtype=float)
        z_r = quat_log(quat_mul(sample.q_tracker_controller, quat_conj(self._q_ref)))
        x_prior, P_prior = kf.x.copy(), kf.P.copy()
        kf.update(np.concatenate([z_p, z_r]))
        # Gate on each block: S is block-diagonal, so its inverse's blocks are the blocks' inverses.
        y, SI = kf.y[:, 0], kf.SI
        d2 = (float(y[:3] @ SI[:3, :3] @ y[:3]), float(y[3:] @ SI[3:, 3:] @ y[3:]))
        if d2[0] <= self._gate and d2[1] <= self._gate:
            self._reset_orientation_error()
            self._coast_s = 0.0
            self._rejected_run = []
            return self._emit(sample.t_s, FilterStatus.TRACKING, mahalanobis_sq=d2)
        kf.x, kf.P = x_prior, P_prior  # undo: the measurement is not used
        self._rejected_run.append((sample.t_s, z_p))
        if len(self._rejected_run) >= self.config.reinit_after_rejections:
            n = len(self._rejected_run)
            return self._reinitialise(sample, f"measurement outside the gate for {n} samples")
        reason = (
            f"outlier: squared Mahalanobis distance {d2[0]:.3g} (position), "
            f"{d2[1]:.3g} (orientation) > {self._gate:.3g}"
        )
        return self._coast(dt, FilterStatus.REJECTED, reason, mahalanobis_sq=d2)

    def _coast(
        self, dt: float, status: FilterStatus, reason: str, mahalanobis_sq: tuple[float, float] | None = None
    ) -> FilteredPose:
        self._coast_s += dt
        if self._coast_s > self.config.max_coast_s:
            self._hold()
            reason = (
                f"{reason}; no measurement for {self._coast_s:.3f} s > {self.config.max_coast_s} s: holding"
            )
            return self._emit(self._t_last, FilterStatus.LOST, reason=reason, mahalanobis_sq=mahalanobis_sq)
        return self._emit(self._t_last, status, reason=reason, mahalanobis_sq=mahalanobis_sq)

    def _hold(self) -> None:
        """Stop extrapolating: keep the pose, zero the velocities, flag the loss."""
        self._lost = True
        self._kf.x[3:6, 0] = 0.0
        self._kf.x[9:12, 0] = 0.0

    def _update_lost(self, sample: DeviceSample, dt: float) -> FilteredPose:
        if not sample.tracking_valid:
            self._coast_s += dt
            reason = sample.invalid_reason or "tracking not valid"
            return self._emit(
                sample.t_s, FilterStatus.LOST, reason=f"{reason}; holding for {self._coast_s:.3f} s"
            )
        self._coast_s += dt
        return self._reinitialise(sample, f"tracking regained after {self._coast_s:.3f} s")

    def _reinitialise(self, sample: DeviceSample, reason: str) -> FilteredPose:
        p_before = self._kf.x[:3, 0].copy()
        v = np.zeros(3)
        run = self._rejected_run
        if not self._lost and len(run) >= 2 and run[-1][0] > run[0][0]:
            v = (run[-1][1] - run[0][1]) / (run[-1][0] - run[0][0])
        self._initialise(sample, v=v)
        jump = np.asarray(sample.p_tracker_controller, dtype=float) - p_before
        return self._emit(sample.t_s, FilterStatus.REINITIALISED, reason=reason, offset_jump_m=jump)

    # --- output --------------------------------------------------------------------------

    def _emit_uninitialised(self, sample: DeviceSample) -> FilteredPose:
        reason = sample.invalid_reason or "tracking not valid"
        return FilteredPose(sample.t_s, None, None, None, None, FilterStatus.UNINITIALISED, reason=reason)

    def _emit(
        self,
        t_s: float,
        status: FilterStatus,
        *,
        reason: str | None = None,
        offset_jump_m: np.ndarray | None = None,
        mahalanobis_sq: tuple[float, float] | None = None,
    ) -> FilteredPose:
        q = self._q_ref
        if self._q_out_prev is not None and float(q @ self._q_out_prev) < 0.0:
            q = -q
        self._q_ref = q  # same rotation; keeps the internal sign continuous too
        self._q_out_prev = q
        x = self._kf.x
        out = FilteredPose(
            t_s=t_s,
            p_tracker_controller=x[:3, 0].copy(),
            q_tracker_controller=q.copy(),
            v_tracker_controller=x[3:6, 0].copy(),
            w_tracker_controller=x[9:12, 0].copy(),
            status=status,
            coast_s=self._coast_s,
            tracking_lost=self._lost,
            offset_jump_m=offset_jump_m,
            mahalanobis_sq=mahalanobis_sq,
            reason=reason,
        )
        self._last = out
        return out
