"""Faults of the simulated devices and sensors, injected into whole runs by configuration.

:class:`FaultConfig` (the ``[faults]`` table of a run's TOML, ``RunConfig.faults``) describes
what goes wrong; everything is off by default and every random choice comes from the run's seed:

- tracking dropouts: a share of the tracker's samples is lost (``tracking_valid=False``),
  one at a time or in bursts of ``dropout_burst_s``;
- outliers: a share of the samples reports a position off by ``outlier_m`` in a random
  direction while claiming to be valid;
- latency spikes: now and then, for ``latency_spike_s``, the pose arrives ``latency_spike_delay_s``
  late (the buttons are on time);
- a stalled device: from each of ``stall_at_s`` for ``stall_s`` no new sample arrives (the
  last one is delivered again, with its old time stamp); a selection made meanwhile arrives
  with the first sample after the stall;
- Xtion frames lost (the capture waits for the next frame) or with holes (rectangles of the
  depth image with no measurement);
- contact spikes: now and then a physics step resolves a contact with a spike, and one object
  (chosen at random: standing, held or in the box) is flung with ``contact_spike_speed_m_s``
  (:class:`~sharedgrasp.sim.contact_spikes.ContactSpikes`), as a penetrating contact resolved
  in one step does in a physics engine.

:class:`FaultyDevice` wraps any :class:`~sharedgrasp.teleop.devices.InputDevice`;
:class:`FaultyXtion` wraps a :class:`~sharedgrasp.sim.xtion.Xtion`. Both count what they did
(:attr:`FaultyDevice.counts`), which the run's summary reports.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from sharedgrasp.errors import ConfigError, SimulationError
from sharedgrasp.messages import DeviceSample

MAX_LOST_FRAMES = 50  # an Xtion that loses this many frames in a row is broken, not flaky


@dataclass(frozen=True)
class FaultConfig:
    """Faults injected into a run (all off by default). Shares are in [0, 1), times in seconds."""

    dropout_fraction: float = 0.0  # share of tracker samples lost
    dropout_burst_s: float = 0.0  # 0: each sample lost on its own; > 0: losses last this long
    outlier_fraction: float = 0.0  # share of samples with a position outlier (still "valid")
    outlier_m: float = 0.10  # size of an outlier [m]
    latency_spike_rate_hz: float = 0.0  # onsets of latency spikes per second
    latency_spike_s: float = 0.3  # how long a spike lasts
    latency_spike_delay_s: float = 0.25  # how late the pose arrives during a spike
    stall_at_s: tuple[float, ...] = ()  # times at which the device stalls
    stall_s: float = 2.0  # how long each stall lasts
    xtion_frame_loss_fraction: float = 0.0  # share of Xtion frames lost
    xtion_hole_fraction: float = 0.0  # share of each frame's pixels in holes (rectangles)
    xtion_holes: int = 3  # rectangles per frame carrying the hole share
    contact_spike_rate_hz: float = 0.0  # onsets of contact spikes per second
    contact_spike_speed_m_s: float = 0.3  # the speed a spike adds to the object it hits

    def validate(self) -> None:
        shares = {
            "dropout_fraction": self.dropout_fraction,
            "outlier_fraction": self.outlier_fraction,
            "xtion_frame_loss_fraction": self.xtion_frame_loss_fraction,
            "xtion_hole_fraction": self.xtion_hole_fraction,
        }
        for name, value in shares.items():
            if not (math.isfinite(value) and 0.0 <= value < 1.0):
                raise ConfigError(f"faults.{name} must be a share in [0, 1), got {value!r}")
        lengths = {
            "dropout_burst_s": self.dropout_burst_s,
            "outlier_m": self.outlier_m,
            "latency_spike_rate_hz": self.latency_spike_rate_hz,
            "latency_spike_s": self.latency_spike_s,
            "latency_spike_delay_s": self.latency_spike_delay_s,
            "stall_s": self.stall_s,
            "contact_spike_rate_hz": self.contact_spike_rate_hz,
            "contact_spike_speed_m_s": self.contact_spike_speed_m_s,
        }
        for name, value in lengths.items():
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"faults.{name} must be finite and >= 0, got {value!r}")
        if any(not (math.isfinite(t) and t >= 0.0) for t in self.stall_at_s):
            raise ConfigError(f"faults.stall_at_s must be times >= 0 [s], got {list(self.stall_at_s)}")
        if self.xtion_holes < 1:
            raise ConfigError(f"faults.xtion_holes must be >= 1, got {self.xtion_holes}")

    @property
    def device_faults(self) -> bool:
        return bool(
            self.dropout_fraction
            or self.outlier_fraction
            or (self.latency_spike_rate_hz and self.latency_spike_s and self.latency_spike_delay_s)
            or (self.stall_at_s and self.stall_s)
        )

    @property
    def xtion_faults(self) -> bool:
        return bool(self.xtion_frame_loss_fraction or self.xtion_hole_fraction)

    @property
    def physics_faults(self) -> bool:
        return bool(self.contact_spike_rate_hz and self.contact_spike_speed_m_s)


@dataclass
class FaultCounts:
    """What a faulty device did to its samples (distinct tracker samples, not reads)."""

    samples: int = 0
    dropped: int = 0
    outliers: int = 0
    delayed: int = 0
    stalled_reads: int = 0
    stalls: int = 0
    outlier_times_s: list = field(default_factory=list)

    def as_dict(self) -> dict:
        return {
            "samples": self.samples,
            "dropped": self.dropped,
            "outliers": self.outliers,
            "delayed": self.delayed,
            "stalled_reads": self.stalled_reads,
            "stalls": self.stalls,
        }


class FaultyDevice:
    """An input device whose tracker misbehaves as ``config`` says (seeded by ``seed``).

    Faults are decided once per distinct sample (by its time stamp), so polling the device
    faster than it samples changes nothing. Buttons and selections are never lost: a stalled
    device delivers a selection made during the stall with its first fresh sample.
    """

    def __init__(self, device, config: FaultConfig, seed: int):
        config.validate()
        self.device = device
        self.config = config
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xFA17]))
        self.counts = FaultCounts()
        self._t_last_raw: float | None = None
        self._last_out: DeviceSample | None = None
        self._burst_until = -math.inf
        self._spike_until = -math.inf
        self._history: deque[DeviceSample] = deque()
        self._stall_out: DeviceSample | None = None  # what a stalled device repeats
        self._pending_select: int | None = None

    # InputDevice
    @property
    def done(self) -> bool:
        return self.device.done

    def close(self) -> None:
        self.device.close()

    def __getattr__(self, name):  # the wrapped device's own attributes (events, params, ...)
        if name == "device":
            raise AttributeError(name)
        return getattr(self.device, name)

    def read(self, t_s: float) -> DeviceSample:
        raw = self.device.read(t_s)
        cfg = self.config
        stalled = any(t0 <= t_s < t0 + cfg.stall_s for t0 in cfg.stall_at_s) and cfg.stall_s > 0
        if stalled and self._last_out is not None:
            if self._stall_out is None:
                self._stall_out = self._last_out
                self.counts.stalls += 1
            if raw.select is not None:
                self._pending_select = raw.select
            self.counts.stalled_reads += 1
            return self._stall_out
        self._stall_out = None
        if self._t_last_raw is not None and raw.t_s == self._t_last_raw and self._last_out is not None:
            out = self._last_out
            # A repeated sample carries its selection once only (the device's own rule).
            if out.select is not None:
                out = out.replace(select=None, trackpad_pressed=False)
            return self._deliver_pending(out)
        self._t_last_raw = raw.t_s
        out = self._fault(raw)
        self._last_out = out
        return self._deliver_pending(out)

    def _deliver_pending(self, out: DeviceSample) -> DeviceSample:
        if self._pending_select is not None and out.select is None:
            out = out.replace(select=self._pending_select, trackpad_pressed=True)
            self._pending_select = None
        return out

    def _fault(self, raw: DeviceSample) -> DeviceSample:
        cfg, c = self.config, self.counts
        c.samples += 1
        t = raw.t_s
        # One fixed set of draws per sample: the sequence of a seed does not depend on the faults.
        u = self._rng.random(4)
        direction = self._rng.standard_normal(3)
        self._history.append(raw)
        while len(self._history) > 1 and self._history[1].t_s <= t - cfg.latency_spike_delay_s:
            self._history.popleft()
        out = raw
        if cfg.latency_spike_rate_hz > 0 and t >= self._spike_until:
            dt = 1.0 / 90.0
            if u[2] < -math.expm1(-cfg.latency_spike_rate_hz * dt):
                self._spike_until = t + cfg.latency_spike_s
        if t < self._spike_until and cfg.latency_spike_delay_s > 0:
            old = self._history[0]
            out = out.replace(
                p_tracker_controller=old.p_tracker_controller,
                q_tracker_controller=old.q_tracker_controller,
                tracking_valid=old.tracking_valid,
                invalid_reason=old.invalid_reason,
            )
            c.delayed += 1
        if self._lost(t, u[0]):
            c.dropped += 1
            previous = self._last_out if self._last_out is not None else out
            return out.replace(
                p_tracker_controller=previous.p_tracker_controller,
                q_tracker_controller=previous.q_tracker_controller,
                tracking_valid=False,
                invalid_reason="tracking lost (injected dropout)",
            )
        # Outliers are a share of all samples: of the samples not lost, f / (1 - dropout share).
        outlier_p = cfg.outlier_fraction / max(1.0 - cfg.dropout_fraction, 1e-12)
        if out.tracking_valid and u[1] < outlier_p:
            c.outliers += 1
            c.outlier_times_s.append(t)
            step = cfg.outlier_m * direction / max(float(np.linalg.norm(direction)), 1e-12)
            out = out.replace(p_tracker_controller=out.p_tracker_controller + step)
        return out

    def _lost(self, t: float, u: float) -> bool:
        cfg = self.config
        if cfg.dropout_fraction <= 0:
            return False
        if cfg.dropout_burst_s <= 0:
            return u < cfg.dropout_fraction
        if t < self._burst_until:
            return True
        # Onsets per free sample so that bursts of L samples cover the share f of all samples:
        # f = p L / (1 + p L)  =>  p = f / (L (1 - f)).
        burst_samples = max(cfg.dropout_burst_s * 90.0, 1.0)
        p = cfg.dropout_fraction / (burst_samples * (1.0 - cfg.dropout_fraction))
        if u < p:
            self._burst_until = t + cfg.dropout_burst_s
            return True
        return False


class FaultyXtion:
    """An Xtion that loses frames and has holes in the frames it delivers (seeded)."""

    def __init__(self, xtion, config: FaultConfig, seed: int):
        config.validate()
        self.xtion = xtion
        self.config = config
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x1D7]))
        self.frames_lost = 0
        self.frames_with_holes = 0

    def __getattr__(self, name):
        if name == "xtion":
            raise AttributeError(name)
        return getattr(self.xtion, name)

    def capture(self, **kwargs):
        from sharedgrasp.sim.camera import deproject
        from sharedgrasp.sim.xtion import XtionFrame

        for _ in range(MAX_LOST_FRAMES):
            if self._rng.random() >= self.config.xtion_frame_loss_fraction:
                break
            self.frames_lost += 1  # the driver waits for the next frame
        else:
            raise SimulationError(f"the Xtion lost {MAX_LOST_FRAMES} frames in a row")
        frame = self.xtion.capture(**kwargs)
        share = self.config.xtion_hole_fraction
        if share <= 0:
            return frame
        h, w = frame.depth_m.shape
        depth = frame.depth_m.copy()
        side = math.sqrt(share * h * w / self.config.xtion_holes)
        for _ in range(self.config.xtion_holes):
            hh, ww = max(1, min(h, round(side))), max(1, min(w, round(side)))
            r0 = int(self._rng.integers(0, h - hh + 1))
            c0 = int(self._rng.integers(0, w - ww + 1))
            depth[r0 : r0 + hh, c0 : c0 + ww] = np.nan  # no return (as the sensor reports it)
        self.frames_with_holes += 1
        points, valid = deproject(depth, frame.intrinsics, frame.T_base_camera)
        colors = frame.rgb[valid].astype(np.float64) / 255.0
        return XtionFrame(
            depth, frame.rgb, frame.intrinsics, frame.T_base_camera, points, colors, frame.segmentation
        )


# --- invariants of a run ------------------------------------------------------------------------

MAX_COMMAND_STEP_M = 0.02  # the command never moves away from the arm by more in one control tick
MAX_COMMAND_STEP_RAD = 0.2  # ... nor turns away by more
MAX_JOINT_STEP_RAD = 0.05  # no measured joint moves more in one tick (5 rad/s at 100 Hz)
HOLD_TOL_M, HOLD_TOL_RAD = 1e-4, 1e-3  # a held command may drift by this much in a tick
JOINT_LIMIT_TOL_RAD = 1e-3  # measured joints: the simulated limit gives by ~2e-5 rad under load


def _angle(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    return 2.0 * np.arccos(np.clip(np.abs(np.sum(qa * qb, axis=1)), 0.0, 1.0))


def run_invariants(trajectory: dict, lower: np.ndarray, upper: np.ndarray, timeline: list) -> dict:
    """Violations of shared control's invariants in one run's trajectory columns.

    - ``command_jumps``: ticks whose commanded end-effector pose moved more than
      :data:`MAX_COMMAND_STEP_M` (or turned more than :data:`MAX_COMMAND_STEP_RAD`) to a pose
      that far from where the arm was. A command that snaps back onto the arm (an automatic
      motion starting at the arm's pose after the arm lagged behind the blended command) is
      counted in ``command_resets``, not as a jump;
    - ``robot_jumps``: ticks in which a measured joint moved more than :data:`MAX_JOINT_STEP_RAD`;
    - ``joint_limits``: ticks with a measured joint outside ``[lower, upper]``;
    - ``moved_while_lost``: ticks without a hand pose (the filter lost it) in which the command
      of an operator-driven state (initial, assistance) moved (more than :data:`HOLD_TOL_M` or
      :data:`HOLD_TOL_RAD`: the held arm settles by ~7e-5 rad per tick at the start);
    - ``automatic_from_lost``: automatic motions (to ``grasping``) started without a hand pose.
    Also the largest steps seen and the ticks without a pose.
    """

    def pose(prefix):
        p = np.column_stack([np.asarray(trajectory[f"{prefix}_{a}_m"], float) for a in "xyz"])
        q = np.column_stack([np.asarray(trajectory[f"{prefix}_q{a}"], float) for a in "xyzw"])
        return p, q

    p, q = pose("ee_desired")
    p_arm, q_arm = pose("ee_actual")
    step = np.linalg.norm(np.diff(p, axis=0), axis=1)
    turn = _angle(q[1:], q[:-1])
    big = (step > MAX_COMMAND_STEP_M) | (turn > MAX_COMMAND_STEP_RAD)
    away = (np.linalg.norm(p[1:] - p_arm[:-1], axis=1) > MAX_COMMAND_STEP_M) | (
        _angle(q[1:], q_arm[:-1]) > MAX_COMMAND_STEP_RAD
    )
    Q = np.column_stack([np.asarray(trajectory[f"q{j}_rad"], float) for j in range(1, 8)])
    joint_step = np.abs(np.diff(Q, axis=0)).max(axis=1, initial=0.0) if len(Q) > 1 else np.zeros(0)
    outside = np.any((Q < lower - JOINT_LIMIT_TOL_RAD) | (Q > upper + JOINT_LIMIT_TOL_RAD), axis=1)
    hand = np.column_stack([np.asarray(trajectory[f"filtered_hand_{a}_m"], float) for a in "xyz"])
    lost = ~np.all(np.isfinite(hand), axis=1)
    state = np.asarray(trajectory["state"]).astype(str)
    operator_driven = np.isin(state, ["initial", "assistance"])
    moved = np.r_[False, (step > HOLD_TOL_M) | (turn > HOLD_TOL_RAD)]
    t = np.asarray(trajectory["t_s"], float)
    starts = [e["t_s"] for e in timeline if e.get("to") == "grasping"]
    idx = np.clip(np.searchsorted(t, np.asarray(starts, float) - 1e-9), 0, max(len(t) - 1, 0))
    return {
        "command_jumps": int(np.sum(big & away)),
        "command_resets": int(np.sum(big & ~away)),
        "robot_jumps": int(np.sum(joint_step > MAX_JOINT_STEP_RAD)),
        "joint_limits": int(outside.sum()),
        "moved_while_lost": int(np.sum(lost & operator_driven & moved & np.r_[False, lost[:-1]])),
        "automatic_from_lost": int(np.sum(lost[idx])) if len(t) else 0,
        "max_step_m": float(step.max(initial=0.0)),
        "max_joint_step_rad": float(joint_step.max(initial=0.0)),
        "ticks_without_pose": int(lost.sum()),
    }
