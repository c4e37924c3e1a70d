"""Injected device and sensor faults: shares, bursts, outliers, stalls, configuration, invariants."""

import numpy as np
import pytest

from sharedgrasp.config import from_dict
from sharedgrasp.errors import ConfigError
from sharedgrasp.messages import DeviceSample
from sharedgrasp.pipeline import RunConfig
from sharedgrasp.teleop.faults import FaultConfig, FaultyDevice, run_invariants

DT = 1.0 / 90.0


class Steady:
    """A 90 Hz device whose hand moves along x at 0.1 m/s; a selection at t = 1 s."""

    done = False

    def read(self, t_s):
        k = int(t_s / DT + 1e-9)
        t = k * DT
        return DeviceSample(
            t_s=t,
            p_tracker_controller=np.array([0.1 * t, 1.0, 0.0]),
            q_tracker_controller=np.array([0.0, 0.0, 0.0, 1.0]),
            select=3 if k == 90 else None,
        )

    def close(self):
        pass


def reads(config, seconds=30.0, seed=0, rate_hz=100.0):
    device = FaultyDevice(Steady(), config, seed)
    return device, [device.read(i / rate_hz) for i in range(int(seconds * rate_hz))]


def distinct(samples):
    out, last = [], None
    for s in samples:
        if s.t_s != last:
            out.append(s)
            last = s.t_s
    return out


def test_dropouts_lose_the_configured_share_of_samples():
    device, samples = reads(FaultConfig(dropout_fraction=0.2))
    lost = np.mean([not s.tracking_valid for s in distinct(samples)])
    assert lost == pytest.approx(0.2, abs=0.02)
    assert device.counts.dropped / device.counts.samples == pytest.approx(lost, abs=1e-9)


def test_burst_dropouts_last_their_duration():
    _, samples = reads(FaultConfig(dropout_fraction=0.2, dropout_burst_s=0.5), seconds=150.0)
    valid = np.array([s.tracking_valid for s in distinct(samples)])
    assert np.mean(~valid) == pytest.approx(0.2, abs=0.05)
    edges = np.flatnonzero(np.diff(valid.astype(int)))
    runs = np.diff(edges)[(~valid)[edges[:-1] + 1]] * DT  # lengths of the lost runs
    assert np.median(runs) == pytest.approx(0.5, abs=2 * DT)


def test_outliers_are_valid_samples_off_by_their_size():
    _, samples = reads(FaultConfig(outlier_fraction=0.05, outlier_m=0.1))
    s = distinct(samples)
    off = np.array([np.linalg.norm(x.p_tracker_controller - [0.1 * x.t_s, 1.0, 0.0]) for x in s])
    assert all(x.tracking_valid for x in s)
    outliers = off > 1e-9
    assert np.mean(outliers) == pytest.approx(0.05, abs=0.01)
    np.testing.assert_allclose(off[outliers], 0.1, atol=1e-12)


def test_a_stalled_device_repeats_its_last_sample_and_keeps_the_selection():
    _, samples = reads(FaultConfig(stall_at_s=(0.5,), stall_s=2.0), seconds=4.0)
    during = [s for i, s in enumerate(samples) if 0.5 <= i / 100.0 < 2.5]
    assert len({s.t_s for s in during}) == 1 and during[0].t_s < 0.5
    selects = [s.select for s in samples if s.select is not None]
    assert selects == [3]  # made during the stall (t = 1 s), delivered once after it
    first_after = next(s for i, s in enumerate(samples) if i / 100.0 >= 2.5)
    assert first_after.select == 3


def test_latency_spikes_deliver_old_poses_on_time():
    device, samples = reads(
        FaultConfig(latency_spike_rate_hz=1.0, latency_spike_s=0.3, latency_spike_delay_s=0.25)
    )
    late = [s for s in distinct(samples) if s.p_tracker_controller[0] < 0.1 * s.t_s - 1e-9]
    assert device.counts.delayed == len(late) > 0
    lag = np.array([s.t_s - s.p_tracker_controller[0] / 0.1 for s in late])
    assert np.all((lag >= 0.25 - 1e-9) & (lag < 0.25 + DT))  # the newest pose at least that old


def test_the_same_seed_gives_the_same_faults():
    config = FaultConfig(dropout_fraction=0.2, outlier_fraction=0.01)
    a = [(s.tracking_valid, *s.p_tracker_controller) for s in reads(config, 10.0, seed=4)[1]]
    b = [(s.tracking_valid, *s.p_tracker_controller) for s in reads(config, 10.0, seed=4)[1]]
    c = [(s.tracking_valid, *s.p_tracker_controller) for s in reads(config, 10.0, seed=5)[1]]
    assert a == b and a != c


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"dropout_fraction": 1.0}, "dropout_fraction must be a share"),
        ({"outlier_m": -0.1}, "outlier_m must be finite and >= 0"),
        ({"stall_at_s": [-1.0]}, "stall_at_s must be times"),
        ({"xtion_holes": 0}, "xtion_holes must be >= 1"),
        ({"dropout_rate": 0.2}, "unknown key"),
    ],
)
def test_fault_configuration_is_validated(table, message):
    with pytest.raises(ConfigError, match=message):
        from_dict(RunConfig, {"faults": table})


def test_no_faults_by_default():
    config = from_dict(RunConfig, {})
    assert not config.faults.device_faults and not config.faults.xtion_faults


def _trajectory(n=50):
    t = np.arange(n) * 0.01
    cols = {"t_s": t, "state": np.array(["initial"] * n, dtype=object)}
    for prefix in ("ee_desired", "ee_actual", "filtered_hand"):
        for a in "xyz":
            cols[f"{prefix}_{a}_m"] = 0.02 * t if a == "x" else np.zeros(n)  # 0.2 mm per tick
        for a in "xyz":
            cols[f"{prefix}_q{a}"] = np.zeros(n)
        cols[f"{prefix}_qw"] = np.ones(n)
    for j in range(1, 8):
        cols[f"q{j}_rad"] = np.zeros(n)
    return cols


def test_invariants_find_each_kind_of_violation():
    lower, upper = -np.ones(7), np.ones(7)
    clean = run_invariants(_trajectory(), lower, upper, [])
    assert {k: clean[k] for k in ("command_jumps", "robot_jumps", "joint_limits", "moved_while_lost")} == {
        "command_jumps": 0,
        "robot_jumps": 0,
        "joint_limits": 0,
        "moved_while_lost": 0,
    }
    bad = _trajectory()
    bad["ee_desired_y_m"][30:] = 0.05  # the command leaves the arm by 5 cm in one tick
    bad["q3_rad"][40:] = 1.2  # beyond the limit, in a jump
    bad["filtered_hand_x_m"][10:13] = np.nan  # the pose is lost while the command moves
    found = run_invariants(bad, lower, upper, [{"t_s": 0.11, "to": "grasping"}])
    assert found["command_jumps"] == 1 and found["robot_jumps"] == 1
    assert found["joint_limits"] == 10 and found["moved_while_lost"] == 2
    assert found["automatic_from_lost"] == 1
    snap = _trajectory()
    snap["ee_desired_y_m"][30] = 0.05  # one tick away, then back onto the arm: a reset
    assert run_invariants(snap, lower, upper, [])["command_resets"] == 1


class FlatXtion:
    """A camera 1 m above a plane: every pixel measured."""

    def __init__(self):
        from sharedgrasp.sim.camera import PinholeIntrinsics

        self.intrinsics = PinholeIntrinsics.from_fov(64, 48, 1.0, 0.8)

    def capture(self):
        from sharedgrasp.sim.camera import deproject
        from sharedgrasp.sim.xtion import XtionFrame

        depth = np.ones((48, 64), np.float32)
        rgb = np.full((48, 64, 3), 200, np.uint8)
        points, valid = deproject(depth, self.intrinsics, np.eye(4))
        return XtionFrame(depth, rgb, self.intrinsics, np.eye(4), points, rgb[valid] / 255.0)


def test_xtion_frames_are_lost_and_have_holes_of_the_configured_share():
    from sharedgrasp.teleop.faults import FaultyXtion

    xtion = FaultyXtion(FlatXtion(), FaultConfig(xtion_frame_loss_fraction=0.5, xtion_hole_fraction=0.1), 0)
    frames = [xtion.capture() for _ in range(40)]
    assert 10 < xtion.frames_lost < 80 and xtion.frames_with_holes == 40
    for f in frames:
        holes = ~f.valid
        assert 0.05 < holes.mean() <= 0.1 + 1e-9  # rectangles may overlap
        assert len(f.points_base) == f.valid.sum() == len(f.colors)
        assert np.all(np.isfinite(f.points_base))


def test_contact_spikes_fling_objects_at_the_configured_rate_and_speed():
    """In a pybullet scene: spikes arrive as a Poisson process of the configured rate, each adds
    exactly the configured speed to one object's velocity, upwards or level, and a seed gives the
    same spikes."""
    from sharedgrasp.sim import Scene, World
    from sharedgrasp.sim.contact_spikes import ContactSpikes

    config = FaultConfig(contact_spike_rate_hz=2.0, contact_spike_speed_m_s=0.2)
    assert config.physics_faults and not FaultConfig().physics_faults
    with World() as world:
        scene = Scene.build(world, "multi")
        spikes = ContactSpikes(scene, config, seed=3)
        import pybullet as p

        checked = 0  # steps with exactly one spike, whose added speed is checked
        for k in range(1000):  # 10 s of 10 ms steps, the objects at rest before each kick
            t = k * 0.01
            for obj in scene.objects.values():
                p.resetBaseVelocity(obj.body_id, [0, 0, 0], [0, 0, 0], physicsClientId=scene.client)
            n_before = len(spikes.spikes)
            spikes.before_step(t, 0.01)
            if len(spikes.spikes) == n_before + 1:  # one spike in this step
                checked += 1
                body = scene.objects[spikes.spikes[-1][1]].body_id
                v = np.asarray(p.getBaseVelocity(body, physicsClientId=scene.client)[0])
                assert np.linalg.norm(v) == pytest.approx(0.2, rel=1e-6) and v[2] >= 0.0
        n = len(spikes.spikes)
        assert checked >= 8  # the speed check ran (rarely do two spikes share a 10 ms step)
        assert 8 <= n <= 35  # Poisson(20): outside [8, 35] has probability below 1e-3
        assert {o for _, o in spikes.spikes} == set(scene.objects)  # every object is hit sometime
        again = ContactSpikes(scene, config, seed=3)
        for k in range(1000):
            again.before_step(k * 0.01, 0.01)
        assert again.spikes == spikes.spikes
        assert spikes.summary()["spikes"] == n


def test_contact_spike_configuration_is_validated():
    with pytest.raises(ConfigError, match="contact_spike_speed_m_s must be finite and >= 0"):
        from_dict(RunConfig, {"faults": {"contact_spike_speed_m_s": -1.0}})
    with pytest.raises(ConfigError, match="contact_spike_rate_hz: expected a finite number"):
        from_dict(RunConfig, {"faults": {"contact_spike_rate_hz": float("inf")}})
