"""SimulatedOperator: determinism, the minimum-jerk profile, closed-loop reaching, tremor, tracker."""

import dataclasses
import math

import numpy as np
import pytest
from scipy.signal import welch
from scipy.spatial.transform import Rotation

from sharedgrasp.config import from_dict
from sharedgrasp.errors import ConfigError, DeviceError, InputError
from sharedgrasp.teleop.display_perception import DisplayPerception
from sharedgrasp.teleop.mapping import MappingConfig, MotionMapper
from sharedgrasp.teleop.operator import (
    ARCMIN_RAD,
    LITERATURE_RANGES,
    Goal,
    OperatorParams,
    PerceptionParams,
    SimulatedOperator,
    TremorGenerator,
    minimum_jerk,
    pick_and_place_goals,
    with_values,
)
from sharedgrasp.teleop.trigger import TriggerModel

DT = 1.0 / 90.0
P_VIEW = np.array([0.1, 0.0, 1.3])  # a head camera above the robot base
P_HAND0 = np.array([0.0, 1.0, -0.3])


def pose(p, rot=None) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.eye(3) if rot is None else rot.as_matrix()
    T[:3, 3] = p
    return T


T_HOME = pose([0.55, -0.2, 0.75])


class PerfectPlant:
    """The end-effector is exactly the mapped (measured) hand pose: observe returns it."""

    def __init__(self, mapper: MotionMapper, q_hand0: np.ndarray):
        self.mapper = mapper
        self.T = mapper.map(P_HAND0, q_hand0)

    def observe(self, t_s: float) -> np.ndarray:
        return self.T

    def feed(self, sample) -> None:
        if sample.tracking_valid:
            self.T = self.mapper.map(sample.p_tracker_controller, sample.q_tracker_controller)


def make(
    goals, *, params=None, seed=0, display="stereo", plant_cls=None, observe_gripper=None, observe_object=None
):
    """An operator on a plant (``PerfectPlant`` unless given); ``observe_gripper(t)`` is the
    finger gap it sees, ``observe_object(t, name)`` where it sees an object, if any."""
    mapper = MotionMapper.from_config(MappingConfig())
    mapper.anchor(T_HOME, P_HAND0)
    _, q0 = mapper.inverse(T_HOME)
    plant = (plant_cls or PerfectPlant)(mapper, q0)
    op = SimulatedOperator(
        goals,
        plant.observe,
        mapper,
        p_tracker_hand_start=P_HAND0,
        q_tracker_hand_start=q0,
        p_base_view=P_VIEW,
        display=display,
        params=params,
        seed=seed,
        observe_gripper=observe_gripper,
        observe_object=observe_object,
    )
    return op, plant


def run(op, plant, t_end, rate_hz=100.0):
    samples, t = [], 0.0
    while t <= t_end and not op.done:
        s = op.read(t)
        plant.feed(s)
        if not samples or s.t_s != samples[-1].t_s:
            samples.append(s)
        t += 1.0 / rate_hz
    return samples


def test_same_seed_same_samples_different_seed_different():
    goals = [Goal(pose([0.7, -0.05, 0.85]))]
    a = run(*make(goals, seed=11), t_end=3.0)
    b = run(*make(goals, seed=11), t_end=3.0)
    c = run(*make(goals, seed=12), t_end=3.0)
    pa, pb, pc = (np.array([s.p_tracker_controller for s in x]) for x in (a, b, c))
    assert len(a) == len(b) and np.array_equal(pa, pb)
    assert np.array_equal([s.trigger for s in a], [s.trigger for s in b])
    n = min(len(a), len(c))
    assert not np.allclose(pa[:n], pc[:n])


def test_minimum_jerk_function_is_the_analytic_profile():
    s = np.linspace(0, 1, 1001)
    x, v = minimum_jerk(s)
    assert np.allclose(x, 10 * s**3 - 15 * s**4 + 6 * s**5)
    assert np.allclose(v, np.gradient(x, s), atol=1e-4)
    assert x[0] == 0 and x[-1] == 1 and v.max() == pytest.approx(1.875)


def test_noiseless_reach_follows_the_minimum_jerk_profile():
    params = OperatorParams().noiseless()
    tol = 0.01
    T_goal = pose([0.75, -0.05, 0.85])
    op, plant = make([Goal(T_goal, tol_pos_m=tol)], params=params)
    samples = run(op, plant, t_end=5.0)
    moves = [e for e in op.events if e.kind == "submovement"]
    assert len(moves) == 1  # without noise the primary movement lands
    assert any(e.kind == "reached" for e in op.events) and op.done
    D = float(np.linalg.norm(T_goal[:3, 3] - T_HOME[:3, 3]))
    T = math.log2(D / (2 * tol) + 1) / params.throughput_bit_s  # Fitts, ISO 9241-9 form
    assert T > params.min_submovement_s
    t0 = moves[0].t_s + params.tracker.latency_s  # the tracker reports the hand 22 ms late
    t = np.array([s.t_s for s in samples])
    p = np.array([s.p_tracker_controller for s in samples])
    inside = (t > t0) & (t < t0 + T)
    u = (p[-1] - P_HAND0) / D
    frac = (p[inside] - P_HAND0) @ u
    expected = (
        10 * ((t[inside] - t0) / T) ** 3 - 15 * ((t[inside] - t0) / T) ** 4 + 6 * ((t[inside] - t0) / T) ** 5
    )
    assert np.allclose(frac, D * expected, atol=1e-9)
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / DT
    assert speed.max() == pytest.approx(1.875 * D / T, rel=2e-3)
    assert np.allclose(plant.T[:3, 3], T_goal[:3, 3], atol=1e-9)


def test_closed_loop_pick_and_place_reaches_every_goal():
    T_grasp = pose([0.74, -0.07, 0.85])
    goals = pick_and_place_goals(T_grasp, np.array([0.5, 0.3, 0.95]), T_HOME, select=2)
    op, plant = make(goals, seed=3)
    t, times, plant_p, selects, triggers = 0.0, [], [], [], []
    while not op.done and t < 90.0:
        s = op.read(t)
        plant.feed(s)
        times.append(t)
        plant_p.append(plant.T[:3, 3].copy())
        if s.select is not None:
            selects.append((t, s.select))
        triggers.append(s.trigger)
        t += 0.01
    reached = [e for e in op.events if e.kind == "reached"]
    idx = np.searchsorted(times, [e.t_s for e in reached])
    reached_errors = [
        np.linalg.norm(plant_p[i] - goals[e.goal].T_base_ee[:3, 3]) for i, e in zip(idx, reached, strict=True)
    ]
    assert op.done and op.goal_index == len(goals)
    assert not [e for e in op.events if e.kind in ("gave_up", "accepted")]
    assert [e.goal for e in reached] == list(range(len(goals)))
    assert [s for _, s in selects] == [2]  # read at 100 Hz from a 90 Hz device: still one event
    assert max(triggers) == 1.0 and triggers[-1] == 0.0
    # The actual error when the operator judged a goal reached: tolerance plus the perception
    # error (stereo depth SD at this distance, across-view SD), 4 SD, plus tremor and tracker noise.
    pp = PerceptionParams()
    dist = np.linalg.norm(T_grasp[:3, 3] - P_VIEW)
    sd = math.hypot(pp.depth_sd_m(dist, "stereo"), math.sqrt(2) * pp.across_view_sd_m)
    assert len(reached_errors) == len(goals)
    assert max(reached_errors) < goals[0].tol_pos_m + 4 * sd + 2e-3


def test_mono_display_perceives_depth_ten_times_worse():
    pp = PerceptionParams()
    # s_z = z^2 d_eta / b at 0.8 m, 1.5 arcmin, b = 63 mm: 4.43 mm (McKee & Taylor 2010 form).
    assert pp.depth_sd_m(0.8, "stereo") == pytest.approx(0.8**2 * 1.5 * ARCMIN_RAD / 0.063)
    assert pp.depth_sd_m(0.8, "stereo") == pytest.approx(4.43e-3, abs=0.01e-3)
    assert pp.depth_sd_m(0.8, "mono") == pytest.approx(10 * pp.depth_sd_m(0.8, "stereo"))


def test_tremor_rms_and_spectral_peak_are_in_the_cited_band():
    gen = TremorGenerator(1e-4, (8.0, 12.0), 90.0, np.random.default_rng(0))
    x = np.array([gen.step() for _ in range(90 * 120)])
    rms_3d = float(np.sqrt(np.mean(np.sum(x**2, axis=1))))
    assert rms_3d == pytest.approx(1e-4, rel=0.05)
    f, psd = welch(x, fs=90.0, nperseg=512, axis=0)
    total = psd.sum(axis=1)
    assert 8.0 <= f[np.argmax(total)] <= 12.0
    band = (f >= 7.0) & (f <= 13.0)
    assert total[band].sum() / total.sum() > 0.8


def test_operator_still_hand_shows_tremor_and_tracker_noise_only():
    base = OperatorParams().noiseless()
    params = dataclasses.replace(base, tremor_rms_m=1e-4)
    op, plant = make([Goal(T_HOME, dwell_s=30.0)], params=params)
    samples = run(op, plant, t_end=20.0)
    p = np.array([s.p_tracker_controller for s in samples])
    dev = p - P_HAND0
    assert float(np.sqrt(np.mean(np.sum(dev**2, axis=1)))) == pytest.approx(1e-4, rel=0.15)
    noisy = dataclasses.replace(params, tremor_rms_m=0.0, tracker=OperatorParams().tracker)
    op, plant = make([Goal(T_HOME, dwell_s=30.0)], params=noisy)
    p = np.array([s.p_tracker_controller for s in run(op, plant, t_end=20.0)])
    assert np.std(p - P_HAND0, axis=0) == pytest.approx([noisy.tracker.position_noise_m] * 3, rel=0.1)


def test_dropouts_flag_samples_and_may_shift_the_offset():
    base = OperatorParams().noiseless()
    params = dataclasses.replace(base, dropout_rate_hz=1.0, reacquire_offset_probability=1.0)
    op, plant = make([Goal(T_HOME, dwell_s=60.0)], params=params, seed=5)
    samples = run(op, plant, t_end=30.0)
    valid = np.array([s.tracking_valid for s in samples])
    assert 0.0 < 1.0 - valid.mean() < 0.2
    assert all("lost" in s.invalid_reason for s in samples if not s.tracking_valid)
    p = np.array([s.p_tracker_controller for s in samples])
    # After each loss the still hand is reported at a new offset.
    offsets = {tuple(np.round(pi - P_HAND0, 12)) for pi, v in zip(p, valid, strict=True) if v}
    assert len(offsets) > 5


def test_pick_and_place_goal_geometry():
    R = Rotation.from_euler("z", 30, degrees=True)
    T_grasp = pose([0.74, -0.07, 0.85], R)
    drop = np.array([0.5, 0.3, 0.95])
    goals = pick_and_place_goals(T_grasp, drop, T_HOME, select=1)
    pre, grasp, lift, over, home = goals
    assert np.allclose(pre.T_base_ee[:3, 3], T_grasp[:3, 3] - 0.12 * R.as_matrix()[:, 0])
    assert np.allclose(pre.T_base_ee[:3, :3], R.as_matrix()) and pre.select == 1
    assert grasp.gripper == "close" and np.array_equal(grasp.T_base_ee, T_grasp)
    assert np.allclose(lift.T_base_ee[:3, 3], T_grasp[:3, 3] + [0, 0, 0.15])
    assert over.gripper == "open" and np.allclose(over.T_base_ee[:3, 3], drop)
    assert np.array_equal(home.T_base_ee, T_HOME) and home.new_phase


def test_bad_input():
    op, plant = make([Goal(T_HOME)])
    op.read(0.5)
    with pytest.raises(DeviceError, match="must not decrease"):
        op.read(0.2)
    with pytest.raises(InputError, match="4x4"):
        Goal(np.eye(3))
    with pytest.raises(InputError, match="gripper"):
        Goal(T_HOME, gripper="squeeze")
    with pytest.raises(InputError, match="display"):
        make([Goal(T_HOME)], display="holo")
    with pytest.raises(ConfigError, match="tremor_band_hz"):
        from_dict(OperatorParams, {"tremor_band_hz": [8.0, 50.0]})
    bad_observe = SimulatedOperator(
        [Goal(T_HOME)],
        lambda t: np.full((4, 4), np.nan),
        plant.mapper,
        p_tracker_hand_start=P_HAND0,
        q_tracker_hand_start=[0, 0, 0, 1],
        p_base_view=P_VIEW,
    )
    with pytest.raises(InputError, match="observe"):
        bad_observe.read(0.0)


def test_defaults_lie_inside_the_literature_ranges():
    params = OperatorParams()
    for key, (lo, hi) in LITERATURE_RANGES.items():
        value = params
        for part in key.split("."):
            value = getattr(value, part)
        assert lo <= value <= hi, key
        swept_value = with_values(params, {key: hi})
        for part in key.split("."):
            swept_value = getattr(swept_value, part)
        assert swept_value == pytest.approx(hi), key
    swept = with_values(params, {"perception.mono_factor": 18.0, "throughput_bit_s": 2.0})
    assert swept.perception.mono_factor == 18.0 and swept.throughput_bit_s == 2.0
    assert params.perception.mono_factor == 10.0  # the original is unchanged
    with pytest.raises(ConfigError, match="unknown operator parameter"):
        with_values(params, {"perception.nope": 1.0})


def test_start_pose_and_view_are_validated():
    mapper = MotionMapper.from_config(MappingConfig())
    mapper.anchor(T_HOME, P_HAND0)
    kwargs = {"p_tracker_hand_start": P_HAND0, "q_tracker_hand_start": [0, 0, 0, 1.0], "p_base_view": P_VIEW}
    for key, bad, match in [
        ("q_tracker_hand_start", [0, 0, 0, 2.0], "unit quaternion"),
        ("p_tracker_hand_start", [0, np.inf, 0], "finite"),
        ("p_base_view", [0, 0], "shape"),
    ]:
        with pytest.raises(InputError, match=match):
            SimulatedOperator([Goal(T_HOME)], lambda t: T_HOME, mapper, **{**kwargs, key: bad})


@pytest.mark.parametrize("display", ["stereo", "mono"])
def test_perceived_position_error_is_largest_along_the_view_axis(display):
    T_ee = pose([0.7, -0.1, 0.9])
    rng = np.random.default_rng(9)
    seeing = DisplayPerception(PerceptionParams(), display, P_VIEW, rng_pose=rng, rng_gap=rng)
    errors = np.array([seeing.pose(T_ee)[:3, 3] - T_ee[:3, 3] for _ in range(3000)])
    ray = T_ee[:3, 3] - P_VIEW
    dist = float(np.linalg.norm(ray))
    u = ray / dist
    along = errors @ u
    across = errors - np.outer(along, u)
    pp = PerceptionParams()
    assert np.std(along) == pytest.approx(pp.depth_sd_m(dist, display), rel=0.06)
    assert np.sqrt(np.mean(np.sum(across**2, axis=1)) / 2) == pytest.approx(pp.across_view_sd_m, rel=0.06)
    assert abs(np.mean(along)) < 4 * pp.depth_sd_m(dist, display) / np.sqrt(len(along))  # no bias


def test_nested_parameters_are_validated_and_the_baseline_can_come_from_the_robot():
    with pytest.raises(ConfigError, match="mono_factor"):
        from_dict(OperatorParams, {"perception": {"mono_factor": 0.5}})
    with pytest.raises(ConfigError, match="rate_hz"):
        from_dict(OperatorParams, {"tracker": {"rate_hz": 0.0}})
    op, _ = make([Goal(T_HOME)])
    assert op.params.perception.stereo_baseline_m == 0.063
    mapper = MotionMapper(np.eye(3))
    mapper.anchor(T_HOME, P_HAND0)
    wide = SimulatedOperator(
        [Goal(T_HOME)],
        lambda t: T_HOME,
        mapper,
        p_tracker_hand_start=P_HAND0,
        q_tracker_hand_start=[0, 0, 0, 1.0],
        p_base_view=P_VIEW,
        stereo_baseline_m=0.12,
    )
    assert wide.params.perception.stereo_baseline_m == 0.12
    assert wide.params.perception.depth_sd_m(0.8, "stereo") == pytest.approx(0.063 / 0.12 * 4.43e-3, rel=1e-3)


def test_a_selection_is_delivered_once_however_often_the_device_is_polled():
    op, plant = make([Goal(T_HOME, select=4, dwell_s=0.5)], params=OperatorParams().noiseless())
    events = []
    for k in range(3000):  # 1 kHz polling of the 90 Hz device for 3 s
        s = op.read(k * 1e-3)
        plant.feed(s)
        if s.select is not None:
            events.append((s.t_s, s.select))
    assert [sel for _, sel in events] == [4]


def test_button_parameters_are_validated():
    with pytest.raises(ConfigError, match="max_grasp_requests"):
        from_dict(OperatorParams, {"max_grasp_requests": 0})
    with pytest.raises(ConfigError, match="click_hold_s"):
        from_dict(OperatorParams, {"click_hold_s": -0.1})
    with pytest.raises(ConfigError, match=r"release_seen_opening_m must be in \(0, 0.05\) m"):
        from_dict(OperatorParams, {"release_seen_opening_m": 0.0})
    with pytest.raises(ConfigError, match="max_release_clicks must be >= 0"):
        from_dict(OperatorParams, {"max_release_clicks": -1})


def test_a_trigger_click_is_press_hold_release_and_unbegun_presses_can_be_cancelled():
    params = OperatorParams()
    ramp, hold = params.trigger_ramp_s, params.click_hold_s
    trigger = TriggerModel(ramp, hold, 0.0)
    t_up = 1.0
    t_released = trigger.click(t_up)
    assert t_released == pytest.approx(t_up + 2 * ramp + hold)
    expected = {
        t_up - 0.01: 0.0,
        t_up + 0.5 * ramp: 0.5,  # linear ramps of trigger_ramp_s
        t_up + ramp + 0.5 * hold: 1.0,
        t_up + ramp + hold + 0.25 * ramp: 0.75,
        t_released + 0.01: 0.0,
    }
    for t, value in expected.items():
        assert trigger.value(t) == pytest.approx(value), t
    # A trigger still pulled is released before the click.
    trigger = TriggerModel(ramp, hold, 0.0)
    trigger.move_to(0.0, 0.0, 1.0)
    t_released = trigger.click(t_up)
    assert trigger.value(t_up + 0.5 * ramp) == pytest.approx(0.5)
    assert trigger.value(t_up + ramp + 0.5 * ramp) == pytest.approx(0.5)
    assert t_released == pytest.approx(t_up + 3 * ramp + hold)
    # Cancelling between the press and the release keeps the release; before the press, drops it.
    trigger = TriggerModel(ramp, hold, 0.0)
    trigger.click(t_up)
    trigger.cancel_presses(t_up + ramp + 0.5 * hold)
    assert trigger.value(t_up + 10.0) == 0.0
    trigger = TriggerModel(ramp, hold, 0.0)
    trigger.click(t_up)
    trigger.cancel_presses(t_up - 0.01)
    assert [trigger.value(t) for t in (t_up, t_up + ramp, t_up + 10)] == [0.0, 0.0, 0.0]
    # The grip button: held for a click's press, cancelled if not yet begun.
    trigger.click_grip(t_up)
    assert [trigger.grip_pressed(t) for t in (t_up - 0.01, t_up, t_up + ramp + hold)] == [False, True, False]
    trigger.cancel_presses(t_up - 0.01)
    assert not trigger.grip_pressed(t_up)


class FrozenWristPlant(PerfectPlant):
    """The end-effector follows the hand's position but keeps its orientation (a wrist on its
    limit): what the operator sees never turns."""

    def feed(self, sample) -> None:
        if sample.tracking_valid:
            R = self.T[:3, :3].copy()
            self.T = self.mapper.map(sample.p_tracker_controller, sample.q_tracker_controller)
            self.T[:3, :3] = R


def test_an_orientation_the_robot_does_not_follow_is_accepted_not_wound_up():
    goal = Goal(pose([0.7, -0.05, 0.85], Rotation.from_rotvec([0.0, 0.0, 0.8])))
    op, plant = make([goal], seed=5, plant_cls=FrozenWristPlant)
    samples = run(op, plant, t_end=60.0)
    kinds = [e.kind for e in op.events]
    assert op.done and "gave_up" not in kinds
    assert [e.detail for e in op.events if e.kind == "accepted"] == [
        f"{goal.label}: the robot does not follow the orientation"
    ]
    # The corrections stop: the hand turned by about the goal's rotation per unfollowed
    # correction (plus the first), not by max_submovements times it.
    n_sub = sum(k == "submovement" for k in kinds)
    assert n_sub <= op.params.unfollowed_corrections + 3
    q0, q1 = samples[0].q_tracker_controller, samples[-1].q_tracker_controller
    turned = (Rotation.from_quat(q1) * Rotation.from_quat(q0).inv()).magnitude()
    assert turned < (op.params.unfollowed_corrections + 1) * 0.8 + 0.3
    # Its position is still brought within tolerance.
    assert np.linalg.norm(plant.T[:3, 3] - goal.T_base_ee[:3, 3]) < goal.tol_pos_m + 5e-3


def test_a_grasp_seen_closed_on_nothing_is_tried_again_from_the_pre_grasp():
    goals = pick_and_place_goals(pose([0.74, -0.07, 0.85]), np.array([0.5, 0.3, 0.95]), T_HOME, select=1)
    closes = []

    def gap_m(t):  # the first close misses (fingers shut), the second holds a 6.5 cm bottle
        return 0.0 if len(closes) < 2 else 0.065

    op, plant = make(goals, seed=2, observe_gripper=gap_m)
    t, last = 0.0, 0.0
    while not op.done and t < 120.0:
        s = op.read(t)
        plant.feed(s)
        if s.trigger == 1.0 and last < 1.0:
            closes.append(t)
        last = s.trigger
        t += 0.01
    kinds = [(e.kind, e.goal) for e in op.events]
    assert op.done and kinds.count(("missed", 1)) == 1
    assert len(closes) == 2
    # After the miss the trigger is released and the pre-grasp (goal 0) is done again.
    i = kinds.index(("missed", 1))
    assert ("goal_done", 0) in kinds[i:] and "gave_up" not in [k for k, _ in kinds]


def test_an_operator_who_keeps_missing_gives_up_after_max_regrasps():
    goals = pick_and_place_goals(pose([0.74, -0.07, 0.85]), np.array([0.5, 0.3, 0.95]), T_HOME)
    params = dataclasses.replace(OperatorParams(), max_regrasps=1)
    op, plant = make(goals, params=params, seed=2, observe_gripper=lambda t: 0.0)
    run(op, plant, t_end=120.0)
    kinds = [e.kind for e in op.events]
    assert op.done and kinds.count("missed") == 1 and kinds.count("gave_up") == 1


def test_every_literature_range_says_what_was_checked_in_which_source():
    from sharedgrasp.teleop.operator import RANGE_CHECKS

    assert set(RANGE_CHECKS) == set(LITERATURE_RANGES)
    for key, check in RANGE_CHECKS.items():
        low, high = LITERATURE_RANGES[key]
        assert low < high and check.source and check.note, key
    assert RANGE_CHECKS["perception.mono_factor"].verified  # read in McKee & Taylor 2010
    assert RANGE_CHECKS["tremor_rms_m"].verified  # read in Wells et al. 2013, Riviere et al. 1997
    assert RANGE_CHECKS["video_latency_s"].verified  # read in the Reachy 2 latency measurements
    # Every range not verified says what was searched and not found.
    for key, check in RANGE_CHECKS.items():
        assert check.verified or "not" in check.note, key


def test_an_abandoned_pick_lets_go_goes_home_and_goes_on_with_the_next_pick():
    """The experimenter ends a pick (its object fell): the trigger is released, the hand goes
    home (the pick's last goal) and the next pick follows; abandoning the last pick sends it home
    and then the operator is done."""
    T_grasp = pose([0.74, -0.07, 0.85])
    drop = np.array([0.5, 0.3, 0.95])
    goals = [
        *pick_and_place_goals(T_grasp, drop, T_HOME, select=1),
        *pick_and_place_goals(T_grasp, drop, T_HOME, select=1),
    ]
    op, plant = make(goals, seed=4)
    t = 0.0
    while not (op.goal_index >= 2 and op.read(t).trigger > 0.9) and t < 60.0:  # closed on the grasp
        plant.feed(op.read(t))
        t += 0.01
    assert op.goal_index == 2 and t < 60.0
    op.abandon_pick(t)
    second = next(i for i in range(1, len(goals)) if goals[i].select is not None)
    assert op.goal_index == second - 1 and goals[second - 1].label == "home"
    t_end = t + 3.0
    while t < t_end:
        plant.feed(op.read(t))
        t += 0.01
    assert op.read(t).trigger == 0.0  # let go
    while op.goal_index < second and t < t_end + 20.0:
        plant.feed(op.read(t))
        t += 0.01
    assert op.goal_index == second
    assert np.linalg.norm(plant.T[:3, 3] - T_HOME[:3, 3]) < 0.05  # went home first
    assert [e.kind for e in op.events].count("pick_abandoned") == 1
    op.abandon_pick(t)  # the last pick ends too: home, and nothing is left to do
    while not op.done and t < t_end + 40.0:
        plant.feed(op.read(t))
        t += 0.01
    assert op.done and op.goal_index == len(goals)


def test_an_object_seen_elsewhere_before_the_grasp_is_reached_for_where_it_is():
    """The bottle slides 5 cm once the pre-grasp is reached: the operator grasps it where it
    now is (the grasp and the lift move with it, the release and home do not); once the hand
    holds it, the object moving with the hand moves no goal."""
    p_bottle = np.array([0.74, -0.07, 0.75])
    slide = np.array([0.0, 0.05, 0.0])
    T_grasp = pose(p_bottle + [0.0, 0.0, 0.10])
    goals = pick_and_place_goals(
        T_grasp, np.array([0.5, 0.3, 0.95]), T_HOME, select=1, target="bottle", p_base_target=p_bottle
    )
    aimed = [g.T_base_ee.copy() for g in goals]
    state = {"slid": False, "held": False}

    def where(t_s, name):
        assert name == "bottle"
        if state["held"]:  # carried: it moves with the hand
            return plant.T[:3, 3] - [0.0, 0.0, 0.10]
        return p_bottle + slide if state["slid"] else p_bottle

    op, plant = make(goals, seed=4, observe_object=where)
    t, at_close = 0.0, None
    while not op.done and t < 120.0:
        s = op.read(t)
        plant.feed(s)
        state["slid"] = state["slid"] or any(e.kind == "goal_done" and e.goal == 0 for e in op.events)
        if s.trigger == 1.0 and at_close is None:
            at_close, state["held"] = plant.T[:3, 3].copy(), True
        t += 0.01
    moved = [e for e in op.events if e.kind == "target_moved"]
    assert op.done and len(moved) == 1 and "5.0 cm" in moved[0].detail
    for k in (1, 2):  # grasp and lift moved by the slide, orientation kept
        np.testing.assert_allclose(op.goals[k].T_base_ee[:3, 3], aimed[k][:3, 3] + slide, atol=1e-12)
        np.testing.assert_allclose(op.goals[k].T_base_ee[:3, :3], aimed[k][:3, :3], atol=1e-12)
    for k in (3, 4):  # release over the box and home: as planned
        np.testing.assert_array_equal(op.goals[k].T_base_ee, aimed[k])
    assert np.linalg.norm(at_close - (T_grasp[:3, 3] + slide)) < 0.02
    assert np.linalg.norm(at_close - T_grasp[:3, 3]) > 0.03


def test_a_goal_aimed_at_an_object_needs_its_name_and_a_finite_position():
    with pytest.raises(InputError, match="p_base_target"):
        Goal(T_HOME, p_base_target=np.zeros(3))
    with pytest.raises(InputError, match="p_base_target"):
        Goal(T_HOME, target="bottle", p_base_target=[0.0, np.nan, 0.0])


class HeldPositionPlant(PerfectPlant):
    """The end-effector keeps its position (an arm held off an obstacle) and turns by 60 % of
    the hand's turn from its start (a wrist that follows each correction, short of the goal)."""

    def feed(self, sample) -> None:
        if sample.tracking_valid:
            if not hasattr(self, "R_start"):
                self.R_start = self.T[:3, :3].copy()
            R_cmd = self.mapper.map(sample.p_tracker_controller, sample.q_tracker_controller)[:3, :3]
            turn = 0.6 * Rotation.from_matrix(R_cmd @ self.R_start.T).as_rotvec()
            self.T = self.T.copy()
            self.T[:3, :3] = Rotation.from_rotvec(turn).as_matrix() @ self.R_start


def test_an_accepted_position_is_not_corrected_again_with_the_orientation():
    """The arm does not follow the position; the wrist follows each correction short of the
    goal. The operator accepts the position and goes on correcting the orientation, without
    the position error: the hand moves at most (corrections before acceptance + 1) times the
    distance, however many orientation corrections follow."""
    T_goal = pose([0.55, -0.05, 0.75], Rotation.from_rotvec([0.0, 0.0, 2.5]))
    op, plant = make([Goal(T_goal)], seed=6, plant_cls=HeldPositionPlant)
    samples = run(op, plant, t_end=60.0)
    kinds = [(e.kind, e.detail) for e in op.events]
    i_accept = next(i for i, (k, d) in enumerate(kinds) if k == "accepted" and "position" in d)
    assert any(k == "submovement" for k, _ in kinds[i_accept:])  # orientation corrections after it
    assert not any(k == "accepted" and "orientation" in d for k, d in kinds)  # the wrist follows
    distance = np.linalg.norm(T_goal[:3, 3] - T_HOME[:3, 3])
    wound = np.linalg.norm(samples[-1].p_tracker_controller - samples[0].p_tracker_controller)
    assert wound < (op.params.unfollowed_corrections + 1) * distance + 0.05
