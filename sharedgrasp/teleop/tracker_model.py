"""What the VR tracker reports of the operator's hand: tremor, white noise, latency, dropouts.

The hand's true pose plus physiological tremor (band-limited 8-12 Hz, Lakie et al., J Physiol
2015; Elble 2003), the Vive's white noise, 90 Hz sampling and occasional losses followed by an
offset jump on reacquisition (Niehorster, Li & Lappe, i-Perception 2017). The latency is the
caller's: it passes the hand pose ``latency_s`` ago.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import butter, sosfilt

from sharedgrasp.geometry import quat_exp, quat_mul
from sharedgrasp.teleop.operator_params import OperatorParams


class TremorGenerator:
    """Physiological tremor: white noise band-passed to 8-12 Hz, scaled to an RMS in 3-D.

    A 2nd-order Butterworth band-pass (4th-order filter) per axis, sampled at the tracker rate,
    filtered in blocks with carried filter state (same samples as one long run). The scale comes
    from the filter's own noise gain (sum of the squared impulse response), so the stationary
    3-D RMS is ``rms_m``; the filter is warmed up before the first sample.
    """

    BLOCK = 256

    def __init__(self, rms_m: float, band_hz: tuple[float, float], rate_hz: float, rng: np.random.Generator):
        self._sos = butter(2, band_hz, btype="bandpass", fs=rate_hz, output="sos")
        impulse = np.zeros(int(20 * rate_hz))
        impulse[0] = 1.0
        gain = math.sqrt(float(np.sum(sosfilt(self._sos, impulse) ** 2)))
        self._scale = (rms_m / math.sqrt(3.0)) / gain if rms_m > 0 else 0.0
        self._rng = rng
        self._zi = np.zeros((self._sos.shape[0], 2, 3))
        self._block = np.zeros((0, 3))
        self._i = 0
        for _ in range(int(2 * rate_hz)):
            self.step()

    def step(self) -> np.ndarray:
        """The next tremor displacement [m], shape (3,)."""
        if self._i >= len(self._block):
            noise = self._rng.standard_normal((self.BLOCK, 3)) * self._scale
            self._block, self._zi = sosfilt(self._sos, noise, axis=0, zi=self._zi)
            self._i = 0
        x = self._block[self._i]
        self._i += 1
        return x


class TrackerModel:
    """The tracker's reports of a hand, one sample per call to :meth:`sense`.

    Random streams: ``rng_sensor`` (white noise), ``rng_drop`` (losses, offsets) and
    ``rng_tremor``; each sample draws from them in a fixed order, so a seed gives one sequence.
    """

    def __init__(
        self,
        params: OperatorParams,
        p_hand_start: np.ndarray,
        q_hand_start: np.ndarray,
        *,
        rng_sensor: np.random.Generator,
        rng_drop: np.random.Generator,
        rng_tremor: np.random.Generator,
    ):
        self.params = params
        tr = params.tracker
        self._dt = tr.dt_s
        self._tremor = TremorGenerator(params.tremor_rms_m, params.tremor_band_hz, tr.rate_hz, rng_tremor)
        self._rng_sensor, self._rng_drop = rng_sensor, rng_drop
        self._dropout_until: float | None = None
        self._offset = np.zeros(3)
        self._last_reported: tuple[np.ndarray, np.ndarray] = (p_hand_start.copy(), q_hand_start.copy())

    def sense(
        self, t_s: float, p_hand: np.ndarray, q_hand: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, bool]:
        """The sample at ``t_s`` of the hand pose ``(p_hand, q_hand)`` (the pose ``latency_s``
        ago): position [m], unit quaternion, and whether it is tracked (a lost sample repeats
        the last tracked one)."""
        tr = self.params.tracker
        tremor = self._tremor.step()
        white = self._rng_sensor.standard_normal(6)
        valid = self._dropout_step(t_s)
        if valid:
            p = p_hand + tremor + self._offset + tr.position_noise_m * white[:3]
            q = quat_mul(quat_exp(tr.orientation_noise_rad * white[3:]), q_hand)
            self._last_reported = (p, q / np.linalg.norm(q))
        p, q = self._last_reported
        return p, q, valid

    def _dropout_step(self, t: float) -> bool:
        """Advance the dropout process; True when this sample is tracked."""
        prm = self.params
        r = self._rng_drop.random(3)
        offset = self._rng_drop.standard_normal(3)
        if self._dropout_until is not None:
            if t < self._dropout_until:
                return False
            self._dropout_until = None
            if r[0] < prm.reacquire_offset_probability:
                self._offset = prm.reacquire_offset_sd_m * offset
            return True
        if r[1] < -math.expm1(-prm.dropout_rate_hz * self._dt):
            lo, hi = prm.dropout_duration_s
            self._dropout_until = t + lo + r[2] * (hi - lo)
            return False
        return True
