"""KalmanPoseFilter and sample validation against a seeded synthetic trajectory with Vive-like noise."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sharedgrasp.config import from_dict
from sharedgrasp.errors import ConfigError
from sharedgrasp.geometry import quat_conj, quat_exp, quat_log, quat_mul
from sharedgrasp.messages import DeviceSample, FilterStatus
from sharedgrasp.teleop.devices import VIVE, validate_sample
from sharedgrasp.teleop.filter import KalmanPoseFilter, PoseFilterConfig

DT = 1.0 / 90.0


def trajectory(n: int = 900):
    """A smooth hand-like motion: sinusoids of 3-5 cm per axis, a slow rotation about a drifting axis."""
    t = np.arange(n) * DT
    amp, freq = np.array([0.05, 0.04, 0.03]), np.array([0.5, 0.3, 0.4])
    p = np.array([0.1, 1.0, -0.3]) + amp * np.sin(2 * np.pi * freq * t[:, None])
    rotvec = np.stack([0.5 * np.sin(2 * np.pi * 0.3 * t), 0.3 * np.sin(2 * np.pi * 0.2 * t), 0.4 * t], axis=1)
    return t, p, Rotation.from_rotvec(rotvec)


def noisy(p, rot, seed=0):
    rng = np.random.default_rng(seed)
    pm = p + rng.normal(0.0, VIVE.position_noise_m, p.shape)
    qm = (Rotation.from_rotvec(rng.normal(0.0, VIVE.orientation_noise_rad, p.shape)) * rot).as_quat()
    return pm, qm


def angle_between(qa, qb):
    return (Rotation.from_quat(qa) * Rotation.from_quat(qb).inv()).magnitude()


def run(samples):
    f = KalmanPoseFilter()
    return [f.update(s) for s in samples]


def test_quaternion_helpers_match_scipy(rng):
    for _ in range(50):
        a, b = Rotation.random(2, random_state=rng.integers(1 << 31))
        ab = quat_mul(a.as_quat(), b.as_quat())
        assert angle_between(ab, (a * b).as_quat()) < 1e-12
        v = rng.normal(size=3) * rng.uniform(0, 1)
        assert angle_between(quat_exp(v), Rotation.from_rotvec(v).as_quat()) < 1e-12
        assert np.allclose(quat_log(a.as_quat()), a.as_rotvec(), atol=1e-12)
        assert np.allclose(quat_log(-a.as_quat()), a.as_rotvec(), atol=1e-12)
        assert angle_between(quat_mul(a.as_quat(), quat_conj(a.as_quat())), [0, 0, 0, 1]) < 1e-12


def test_gate_is_the_chi_square_table_value():
    # chi-square, 3 degrees of freedom, upper 0.1 % point: 16.266 (standard tables).
    assert KalmanPoseFilter().gate_threshold == pytest.approx(16.266, abs=1e-3)


def test_filtered_error_is_lower_than_raw():
    t, p, rot = trajectory()
    pm, qm = noisy(p, rot)
    out = run(DeviceSample(ti, pi, qi) for ti, pi, qi in zip(t, pm, qm, strict=True))
    assert all(o.status == FilterStatus.TRACKING for o in out)
    pe = np.array([o.p_tracker_controller for o in out])
    qe = np.array([o.q_tracker_controller for o in out])
    settled = slice(90, None)
    rms = lambda e: float(np.sqrt(np.mean(e[settled] ** 2)))  # noqa: E731
    raw_p, filt_p = rms(np.linalg.norm(pm - p, axis=1)), rms(np.linalg.norm(pe - p, axis=1))
    raw_r, filt_r = rms(angle_between(qm, rot.as_quat())), rms(angle_between(qe, rot.as_quat()))
    assert filt_p < 0.85 * raw_p
    assert filt_r < 0.95 * raw_r
    # The velocity estimate follows the analytic derivative.
    v_true = np.gradient(p, DT, axis=0)
    ve = np.array([o.v_tracker_controller for o in out])
    assert np.sqrt(np.mean(np.sum((ve - v_true)[settled] ** 2, axis=1))) < 0.05


def test_predicts_through_ten_dropped_samples():
    t, p, rot = trajectory()
    pm, qm = noisy(p, rot, seed=1)
    dropped = range(400, 410)
    samples = [
        DeviceSample(ti, pi, qi, tracking_valid=i not in dropped)
        for i, (ti, pi, qi) in enumerate(zip(t, pm, qm, strict=True))
    ]
    out = run(samples)
    for k, i in enumerate(dropped):
        assert out[i].status == FilterStatus.COASTING
        assert out[i].coast_s == pytest.approx((k + 1) * DT)
        assert not out[i].tracking_lost
    # Constant-velocity extrapolation error: 0.5 a_max t^2 plus a few noise SDs of the estimate.
    a_max = float(np.max(np.linalg.norm(np.gradient(np.gradient(p, DT, axis=0), DT, axis=0), axis=1)))
    bound = 0.5 * a_max * (10 * DT) ** 2 + 2e-3
    err = [np.linalg.norm(out[i].p_tracker_controller - p[i]) for i in dropped]
    assert max(err) < bound
    assert out[410].status == FilterStatus.TRACKING
    assert out[410].coast_s == 0.0


def test_outlier_jump_of_ten_centimetres_is_rejected():
    t, p, rot = trajectory()
    pm, qm = noisy(p, rot, seed=2)
    pm[300] += np.array([0.1, 0.0, 0.0])
    out = run(DeviceSample(ti, pi, qi) for ti, pi, qi in zip(t, pm, qm, strict=True))
    assert out[300].status == FilterStatus.REJECTED
    assert out[300].mahalanobis_sq[0] > KalmanPoseFilter().gate_threshold
    assert "outlier" in out[300].reason
    assert np.linalg.norm(out[300].p_tracker_controller - p[300]) < 2e-3
    assert out[301].status == FilterStatus.TRACKING


@pytest.mark.parametrize(
    ("p_bad", "q_bad", "reason"),
    [
        ([math.nan, 0.0, 0.0], [0, 0, 0, 1.0], "position is not finite"),
        ([0.0, math.inf, 0.0], [0, 0, 0, 1.0], "position is not finite"),
        ([0.0, 0.0, 0.0], [0, 0, math.nan, 1.0], "quaternion is not finite"),
        ([0.0, 0.0, 0.0], [0, 0, 0.5, 1.2], "norm"),
    ],
)
def test_corrupt_samples_are_flagged_and_the_pose_held(p_bad, q_bad, reason):
    rng = np.random.default_rng(3)
    p0, q0 = np.array([0.2, 1.1, -0.4]), Rotation.from_euler("xyz", [0.1, 0.2, 0.3]).as_quat()
    f = KalmanPoseFilter()
    for i in range(90):  # a still hand, Vive noise
        f.update(DeviceSample(i * DT, p0 + rng.normal(0, VIVE.position_noise_m, 3), q0))
    good = f.update(DeviceSample(90 * DT, p0, q0))
    checked = validate_sample(DeviceSample(91 * DT, p_bad, q_bad))
    assert not checked.tracking_valid and reason in checked.invalid_reason
    out = [f.update(DeviceSample((91 + k) * DT, p_bad, q_bad)) for k in range(30)]
    assert out[0].status == FilterStatus.COASTING and reason in out[0].reason
    assert np.linalg.norm(out[0].p_tracker_controller - good.p_tracker_controller) < 1e-3
    lost = [o for o in out if o.status == FilterStatus.LOST]
    assert lost and all(o.tracking_lost for o in lost)
    assert lost[0].coast_s > PoseFilterConfig().max_coast_s
    held = np.array([o.p_tracker_controller for o in lost])
    assert np.all(held == held[0])  # holding: exactly the same pose
    assert np.linalg.norm(held[0] - p0) < 3e-3
    assert all(np.all(np.isfinite(o.p_tracker_controller)) for o in out)


def test_quaternion_output_is_unit_and_sign_continuous():
    t, p, rot = trajectory(600)
    pm, qm = noisy(p, rot, seed=4)
    flips = np.random.default_rng(5).choice([-1.0, 1.0], size=len(t))
    qm = qm * flips[:, None]  # the device may send either sign
    out = run(DeviceSample(ti, pi, qi) for ti, pi, qi in zip(t, pm, qm, strict=True))
    qe = np.array([o.q_tracker_controller for o in out])
    assert np.allclose(np.linalg.norm(qe, axis=1), 1.0, atol=1e-12)
    assert np.all(np.sum(qe[1:] * qe[:-1], axis=1) > 0.0)
    assert np.max(angle_between(qe[90:], rot.as_quat()[90:])) < math.radians(0.3)


def test_reacquisition_after_a_long_loss_reinitialises_at_once():
    t, p, rot = trajectory()
    pm, qm = noisy(p, rot, seed=6)
    offset = np.array([0.02, -0.01, 0.005])
    lost = range(300, 345)  # 0.5 s without tracking
    samples = []
    for i, (ti, pi, qi) in enumerate(zip(t, pm, qm, strict=True)):
        samples.append(DeviceSample(ti, pi + (offset if i >= 345 else 0.0), qi, tracking_valid=i not in lost))
    out = run(samples)
    assert out[344].status == FilterStatus.LOST
    first = out[345]
    assert first.status == FilterStatus.REINITIALISED
    assert np.allclose(first.p_tracker_controller, pm[345] + offset)
    assert np.allclose(first.offset_jump_m, pm[345] + offset - out[344].p_tracker_controller)
    # Tracking continues on the new (offset) trajectory without smearing the jump.
    assert all(o.status == FilterStatus.TRACKING for o in out[346:])
    err = [np.linalg.norm(out[i].p_tracker_controller - (p[i] + offset)) for i in range(350, 360)]
    assert max(err) < 3e-3


def test_offset_jump_after_a_brief_loss_is_rejected_then_reinitialised():
    t, p, rot = trajectory()
    pm, qm = noisy(p, rot, seed=7)
    offset = np.array([0.0, 0.03, 0.0])
    gap = range(300, 305)
    samples = [
        DeviceSample(ti, pi + (offset if i >= 305 else 0.0), qi, tracking_valid=i not in gap)
        for i, (ti, pi, qi) in enumerate(zip(t, pm, qm, strict=True))
    ]
    out = run(samples)
    n = PoseFilterConfig().reinit_after_rejections
    assert [o.status for o in out[305 : 305 + n - 1]] == [FilterStatus.REJECTED] * (n - 1)
    reinit, before = out[305 + n - 1], out[305 + n - 2]
    assert reinit.status == FilterStatus.REINITIALISED
    # The jump is the measurement minus the constant-velocity prediction it replaced.
    predicted = before.p_tracker_controller + DT * before.v_tracker_controller
    assert np.allclose(reinit.offset_jump_m, pm[305 + n - 1] + offset - predicted, atol=1e-12)
    assert np.linalg.norm(reinit.offset_jump_m - offset) < 1e-2
    err = [np.linalg.norm(out[i].p_tracker_controller - (p[i] + offset)) for i in range(305 + n + 5, 330)]
    assert max(err) < 3e-3


def test_time_stamps_and_uninitialised_state():
    f = KalmanPoseFilter()
    first = f.update(DeviceSample(0.0, [0, 0, 0], [0, 0, 0, 1], tracking_valid=False))
    assert first.status == FilterStatus.UNINITIALISED and not first.has_pose
    a = f.update(DeviceSample(0.1, [0.1, 0, 0], [0, 0, 0, 1]))
    assert a.status == FilterStatus.TRACKING and a.has_pose
    assert f.update(DeviceSample(0.1, [0.5, 0, 0], [0, 0, 0, 1])) is a  # same stamp: no new data
    back = f.update(DeviceSample(0.05, [0.1, 0, 0], [0, 0, 0, 1]))
    assert back.status == FilterStatus.REJECTED and "before" in back.reason


def test_config_is_validated():
    with pytest.raises(ConfigError, match="gate_probability"):
        from_dict(PoseFilterConfig, {"gate_probability": 1.5})
    with pytest.raises(ConfigError, match="unknown key"):
        from_dict(PoseFilterConfig, {"gate": 0.9})
    assert from_dict(PoseFilterConfig, {"max_coast_s": 0.2}).max_coast_s == 0.2


def test_button_values_are_validated():
    bad = validate_sample(DeviceSample(0.0, [0, 0, 0], [0, 0, 0, 1], trigger=math.nan))
    assert not bad.buttons_valid and bad.trigger == 0.0 and "not finite" in bad.invalid_reason
    assert bad.tracking_valid
    clipped = validate_sample(DeviceSample(0.0, [0, 0, 0], [0, 0, 0, 1], trigger=1.2))
    assert clipped.trigger == 1.0 and clipped.buttons_valid and "clipped" in clipped.invalid_reason
    hmd = validate_sample(
        DeviceSample(0.0, [0, 0, 0], [0, 0, 0, 1], p_tracker_hmd=[0, math.nan, 0], q_tracker_hmd=[0, 0, 0, 1])
    )
    assert hmd.p_tracker_hmd is None and hmd.tracking_valid and "hmd" in hmd.invalid_reason
    almost = validate_sample(DeviceSample(0.0, [0, 0, 0], [0, 0, 0, 1.0000004]))
    assert almost.tracking_valid and np.linalg.norm(almost.q_tracker_controller) == pytest.approx(
        1.0, abs=1e-15
    )


def test_a_gap_without_samples_is_a_loss_not_an_extrapolation():
    f = KalmanPoseFilter()
    for i in range(60):  # moving at 0.5 m/s along x
        out = f.update(DeviceSample(i * DT, [0.5 * i * DT, 1.0, 0.0], [0, 0, 0, 1.0]))
    assert out.v_tracker_controller[0] == pytest.approx(0.5, rel=0.05)
    p_last = out.p_tracker_controller
    after = f.update(DeviceSample(59 * DT + 1.0, [0.2, 1.0, 0.0], [0, 0, 0, 1.0]))  # 1 s later
    assert after.status == FilterStatus.REINITIALISED
    assert np.allclose(after.p_tracker_controller, [0.2, 1.0, 0.0])
    assert np.allclose(after.offset_jump_m, np.array([0.2, 1.0, 0.0]) - p_last)  # from the held pose
    assert after.coast_s == 0.0 and "after 1.000 s" in after.reason
    f2 = KalmanPoseFilter()
    for i in range(60):
        f2.update(DeviceSample(i * DT, [0.5 * i * DT, 1.0, 0.0], [0, 0, 0, 1.0]))
    lost = f2.update(DeviceSample(59 * DT + 1.0, [0, 0, 0], [0, 0, 0, 1.0], tracking_valid=False))
    assert lost.status == FilterStatus.LOST and np.allclose(lost.p_tracker_controller, p_last)


def test_innovations_are_chi_square_on_data_from_the_filter_model():
    """On data drawn from the filter's own model (DWNA, Vive noise), the normalised innovation
    squared of each 3-D block averages 3 (chi-square with 3 degrees of freedom): Q, R, F and the
    orientation error state are consistent."""
    rng = np.random.default_rng(8)
    cfg = PoseFilterConfig()
    n = 3000
    p, v = np.array([0.0, 1.0, 0.0]), np.zeros(3)
    q, w = np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3)
    f = KalmanPoseFilter(cfg)
    nis = []
    for k in range(n):
        z_p = p + rng.normal(0.0, cfg.position_noise_m, 3)
        z_q = quat_mul(quat_exp(rng.normal(0.0, cfg.orientation_noise_rad, 3)), q)
        out = f.update(DeviceSample(k * DT, z_p, z_q))
        if k > 100:
            assert out.status == FilterStatus.TRACKING or out.status == FilterStatus.REJECTED
            if out.mahalanobis_sq is not None:
                nis.append(out.mahalanobis_sq)
        a = rng.normal(0.0, cfg.accel_noise_m_s2, 3)  # piecewise-constant acceleration
        alpha = rng.normal(0.0, cfg.angular_accel_noise_rad_s2, 3)
        p, v = p + v * DT + 0.5 * a * DT**2, v + a * DT
        q, w = quat_mul(quat_exp(w * DT + 0.5 * alpha * DT**2), q), w + alpha * DT
    nis = np.array(nis)
    assert len(nis) > 2800
    # Mean of n chi-square(3) values: 3 with SD sqrt(6 / n) = 0.045.
    assert 2.8 < nis[:, 0].mean() < 3.2
    assert 2.8 < nis[:, 1].mean() < 3.2
