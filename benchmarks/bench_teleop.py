"""The teleoperation input chain per sample, against a plain numpy Kalman filter in the same run.

- ``KalmanPoseFilter.update`` (filterpy, position + error-state orientation, gating) per sample;
- the same constant-velocity position model stepped with filterpy's ``KalmanFilter`` alone;
- a plain numpy constant-velocity Kalman filter on the position with the same chi-square gate
  (the obvious hand-written alternative): read the ratios in the table;
- ``MotionMapper.map`` (eq. 2-3) per call;
- ``SimulatedOperator.read`` per 90 Hz tracker tick against a perfect plant.

Run: ``python -m pytest benchmarks/bench_teleop.py --benchmark-only``
"""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.common import Q_discrete_white_noise
from filterpy.kalman import KalmanFilter
from scipy.spatial.transform import Rotation

from sharedgrasp.messages import DeviceSample
from sharedgrasp.teleop.devices import VIVE
from sharedgrasp.teleop.filter import KalmanPoseFilter, PoseFilterConfig
from sharedgrasp.teleop.mapping import MappingConfig, MotionMapper
from sharedgrasp.teleop.operator import Goal, SimulatedOperator

DT = VIVE.dt_s
ROUNDS, ITERATIONS = 20, 400
N = ROUNDS * ITERATIONS + 10


@pytest.fixture(scope="module")
def stream():
    """Seeded controller samples of a moving hand with Vive noise."""
    rng = np.random.default_rng(0)
    t = np.arange(N) * DT
    p = np.array([0.1, 1.0, -0.3]) + 0.05 * np.sin(2 * np.pi * 0.5 * t)[:, None] * [1.0, 0.8, 0.6]
    p_meas = p + rng.normal(0.0, VIVE.position_noise_m, p.shape)
    rot = Rotation.from_rotvec(np.stack([0.3 * np.sin(t), 0.2 * np.cos(t), 0.4 * t], axis=1))
    q_meas = (Rotation.from_rotvec(rng.normal(0.0, VIVE.orientation_noise_rad, p.shape)) * rot).as_quat()
    samples = [DeviceSample(ti, pi, qi) for ti, pi, qi in zip(t, p_meas, q_meas, strict=True)]
    return t, p_meas, samples


def per_sample(benchmark, step):
    counter = iter(range(N))
    benchmark.pedantic(lambda: step(next(counter)), rounds=ROUNDS, iterations=ITERATIONS, warmup_rounds=0)


def test_pose_filter_update(benchmark, stream):
    _, _, samples = stream
    f = KalmanPoseFilter()
    per_sample(benchmark, lambda k: f.update(samples[k]))


def test_filterpy_position_only(benchmark, stream):
    _, p_meas, _ = stream
    cfg = PoseFilterConfig()
    kf = KalmanFilter(dim_x=6, dim_z=3)
    kf.F = np.eye(6)
    kf.F[:3, 3:] = np.eye(3) * DT
    kf.Q = Q_discrete_white_noise(2, DT, cfg.accel_noise_m_s2**2, block_size=3, order_by_dim=False)
    kf.H = np.hstack([np.eye(3), np.zeros((3, 3))])
    kf.R = np.eye(3) * cfg.position_noise_m**2
    kf.x = np.concatenate([p_meas[0], np.zeros(3)])[:, None]

    def step(k):
        kf.predict()
        kf.update(p_meas[k])

    per_sample(benchmark, step)


class NumpyCVKalman:
    """A hand-written constant-velocity Kalman filter on the position with a chi-square gate."""

    def __init__(self, p0, cfg: PoseFilterConfig, gate: float):
        self.x = np.concatenate([p0, np.zeros(3)])
        self.P = np.diag([cfg.position_noise_m**2] * 3 + [cfg.initial_velocity_sd_m_s**2] * 3)
        self.F = np.eye(6)
        self.F[:3, 3:] = np.eye(3) * DT
        g = np.array([0.5 * DT * DT, DT])
        self.Q = np.kron(np.outer(g, g), np.eye(3)) * cfg.accel_noise_m_s2**2
        self.R = np.eye(3) * cfg.position_noise_m**2
        self.gate = gate

    def step(self, z):
        x = self.F @ self.x
        P = self.F @ self.P @ self.F.T + self.Q
        y = z - x[:3]
        S = P[:3, :3] + self.R
        if y @ np.linalg.solve(S, y) > self.gate:
            self.x, self.P = x, P
            return
        K = np.linalg.solve(S, P[:3, :]).T
        self.x = x + K @ y
        self.P = P - K @ P[:3, :]


def test_numpy_cv_kalman_position_only(benchmark, stream):
    _, p_meas, _ = stream
    kf = NumpyCVKalman(p_meas[0], PoseFilterConfig(), KalmanPoseFilter().gate_threshold)
    per_sample(benchmark, lambda k: kf.step(p_meas[k]))


def test_motion_mapping(benchmark, stream):
    _, _, samples = stream
    m = MotionMapper.from_config(MappingConfig())
    m.anchor(np.eye(4), samples[0].p_tracker_controller)
    per_sample(benchmark, lambda k: m.map(samples[k].p_tracker_controller, samples[k].q_tracker_controller))


def test_operator_read_per_tick(benchmark):
    mapper = MotionMapper.from_config(MappingConfig())
    T_home = np.eye(4)
    T_home[:3, 3] = [0.55, -0.2, 0.75]
    p0 = np.array([0.0, 1.0, -0.3])
    mapper.anchor(T_home, p0)
    _, q0 = mapper.inverse(T_home)
    goals = []
    for i in range(40):  # a long back-and-forth task, so the operator keeps moving
        T = T_home.copy()
        T[:3, 3] += [0.2 * (i % 2), 0.1 * ((i // 2) % 2), 0.05]
        goals.append(Goal(T))
    state = {"T": T_home}

    op = SimulatedOperator(
        goals,
        lambda t: state["T"],
        mapper,
        p_tracker_hand_start=p0,
        q_tracker_hand_start=q0,
        p_base_view=np.array([0.1, 0.0, 1.3]),
        seed=0,
    )

    def tick(k):
        s = op.read(k * DT)
        state["T"] = mapper.map(s.p_tracker_controller, s.q_tracker_controller)

    per_sample(benchmark, tick)
