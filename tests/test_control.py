"""Shared control: authority (eq. 11), blending (eq. 12-13) and the four-state machine (Fig. 7)."""

import itertools
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sharedgrasp.control.policies import (
    DirectPolicy,
    FixedAlphaPolicy,
    SigmoidSlerpPolicy,
    blend_sigmoid_slerp,
    make_policy,
)
from sharedgrasp.control.shared_control import ControllerConfig, SharedController
from sharedgrasp.errors import ConfigError, InputError
from sharedgrasp.geometry import make_pose, rotation_angle, translate_along_approach
from sharedgrasp.messages import ControlInput, ControlState, GraspPhase, GraspTarget, RobotFeedback

DT = 0.01  # 100 Hz control


def grasp_pose(p=(0.74, -0.07, 0.60)):
    # approach +x (forward), closing axis +y: grasp frame axes = base axes
    return make_pose(np.eye(3), np.array(p))


# -- authority ------------------------------------------------------------------------------------
def test_authority_bounds_endpoints_and_formula():
    pol = SigmoidSlerpPolicy(sigma=10.0)
    d = np.linspace(-0.1, 0.6, 7001)
    alpha = np.array([pol.authority(x) for x in d])
    assert np.all((alpha >= 0) & (alpha <= 1))
    assert pol.authority(0.0) == pytest.approx(0.0, abs=1e-12)
    assert pol.authority(0.3) == 1.0 and pol.authority(1.0) == 1.0 and pol.authority(math.inf) == 1.0
    # independent evaluation of the rescaled logistic at D = 0.09 m (a = 0.3)
    s = lambda a: 1 / (1 + math.exp(-10 * (a - 0.5)))  # noqa: E731
    assert pol.authority(0.09) == pytest.approx((s(0.3) - s(0)) / (s(1) - s(0)), rel=1e-12)
    assert np.all(np.diff(alpha[(d >= 0) & (d <= 0.3)]) >= -1e-15)  # monotone in the distance


def test_authority_is_continuous_including_the_radius():
    pol = SigmoidSlerpPolicy(sigma=12.0)
    d = np.linspace(0.0, 0.5, 50001)  # step 1e-5 m
    alpha = np.array([pol.authority(x) for x in d])
    # Lipschitz bound of the rescaled logistic: sigma/4/(s1-s0)/d per metre
    lipschitz = 12.0 / 4 / (1 / (1 + math.exp(-6)) - 1 / (1 + math.exp(6))) / 0.3
    assert np.abs(np.diff(alpha)).max() <= lipschitz * 1e-5 * 1.001


def test_policy_factory_and_bad_parameters():
    assert isinstance(make_policy("direct"), DirectPolicy)
    with pytest.raises(ConfigError, match="valid"):
        make_policy("telepathy")
    with pytest.raises(ConfigError):
        SigmoidSlerpPolicy(sigma=-1)
    with pytest.raises(ConfigError):
        FixedAlphaPolicy(alpha=1.5)


# -- blending -------------------------------------------------------------------------------------
def test_blend_endpoints_and_slerp_midpoint():
    rng = np.random.default_rng(3)
    R_h, R_g = Rotation.random(2, random_state=7).as_matrix()
    T_h = make_pose(R_h, rng.normal(size=3))
    T_g = make_pose(R_g, rng.normal(size=3))
    np.testing.assert_allclose(blend_sigmoid_slerp(T_h, T_g, 1.0), T_h, atol=1e-12)  # alpha 1: human
    np.testing.assert_allclose(blend_sigmoid_slerp(T_h, T_g, 0.0), T_g, atol=1e-12)  # alpha 0: robot
    mid = blend_sigmoid_slerp(T_h, T_g, 0.25)
    np.testing.assert_allclose(mid[:3, 3], 0.75 * T_g[:3, 3] + 0.25 * T_h[:3, 3])  # eq. 12
    total = rotation_angle(R_h, R_g)
    # eq. 13 with 1 - alpha = 0.75: on the geodesic, 3/4 of the way from R_h to R_g
    assert rotation_angle(R_h, mid[:3, :3]) == pytest.approx(0.75 * total, abs=1e-9)
    assert rotation_angle(mid[:3, :3], R_g) == pytest.approx(0.25 * total, abs=1e-9)


def test_blend_stays_continuous_while_the_hand_turns_through_the_opposite_of_the_goal():
    """The hand turns at 0.01 rad per tick about z through the orientation opposite the goal's
    (theta passing pi): recomputed from scratch, the half-way blend jumps by about pi in one
    tick; given the previous command it moves by at most the hand's own turn per tick (half of
    it on the near side, a little over on the far side) and where no flip is near it is the
    plain blend to the bit."""
    T_g = make_pose(np.eye(3), np.zeros(3))
    steps = np.arange(-60, 61) * 0.01
    hands = [make_pose(Rotation.from_rotvec([0.0, 0.0, np.pi + a]).as_matrix(), np.zeros(3)) for a in steps]
    fresh = [blend_sigmoid_slerp(T_h, T_g, 0.5) for T_h in hands]
    jumps_fresh = [rotation_angle(a[:3, :3], b[:3, :3]) for a, b in itertools.pairwise(fresh)]
    assert max(jumps_fresh) > 3.0
    previous, kept = None, []
    for T_h in hands:
        previous = blend_sigmoid_slerp(T_h, T_g, 0.5, previous)
        kept.append(previous)
    jumps_kept = [rotation_angle(a[:3, :3], b[:3, :3]) for a, b in itertools.pairwise(kept)]
    assert max(jumps_kept) <= 0.01 + 1e-9
    # Before the flip the command is the plain blend, bit for bit; after it, the far side's.
    np.testing.assert_array_equal(kept[0], fresh[0])
    assert rotation_angle(kept[-1][:3, :3], fresh[-1][:3, :3]) > 3.0
    # Far from any flip the previous command changes nothing.
    T_h = make_pose(Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix(), np.ones(3))
    np.testing.assert_array_equal(blend_sigmoid_slerp(T_h, T_g, 0.4, T_h), blend_sigmoid_slerp(T_h, T_g, 0.4))


# -- the state machine ---------------------------------------------------------------------------
class Plant:
    """A perfect robot plus a motion mapping that re-anchors like the real one."""

    def __init__(self):
        self.offset = np.eye(4)  # T_cmd = offset @ T_hand after re-anchoring
        self.gripper_closed_at = None

    def mapped(self, T_hand_raw):
        return self.offset @ T_hand_raw

    def reanchor(self, T_cmd, T_hand_raw):
        self.offset = T_cmd @ np.linalg.inv(T_hand_raw)


def run_reach(controller, path, trigger=None, select_at=0, release_at=None, arm_pose=None):
    """``arm_pose(out)`` (optional): the measured end-effector pose given the previous output;
    None reports no pose (the arm assumed to follow)."""
    plant = Plant()
    outs = []
    for k, T_raw in enumerate(path):
        t = k * DT
        inp = ControlInput(
            t_s=t,
            T_base_hand=plant.mapped(T_raw),
            trigger=bool(trigger[k])
            if trigger is not None
            else (release_at is not None and k < release_at and k > 5),
            select=1 if k == select_at else None,
        )
        closing = outs and outs[-1].gripper_close
        if closing and plant.gripper_closed_at is None:
            plant.gripper_closed_at = t + 0.3
        if not closing:
            plant.gripper_closed_at = None
        fb = RobotFeedback(
            gripper_closed=plant.gripper_closed_at is not None and t >= plant.gripper_closed_at,
            T_base_ee=arm_pose(outs[-1]) if arm_pose is not None and outs else None,
        )
        out = controller.update(inp, fb)
        if out.reanchor:
            plant.reanchor(out.T_base_ee_cmd, T_raw)
        outs.append(out)
    return outs


def straight_path(p0, p1, speed_m_s, hold_s=0.0, R=None):
    R = np.eye(3) if R is None else R
    n = int(np.linalg.norm(np.subtract(p1, p0)) / speed_m_s / DT)
    pts = [np.asarray(p0) + (np.asarray(p1) - p0) * i / n for i in range(n + 1)]
    pts += [np.asarray(p1)] * int(hold_s / DT)
    return [make_pose(R, p) for p in pts]


def test_full_cycle_states_and_no_jumps():
    T_g = grasp_pose()
    pre = translate_along_approach(T_g, -0.12)[:3, 3]
    start = pre + np.array([-0.45, -0.05, 0.10])
    R_hand = Rotation.from_euler("xyz", [0.2, -0.1, 0.3]).as_matrix()  # hand not aligned with grasp
    path = straight_path(start, pre + [-0.05, 0, 0.0], 0.5, hold_s=6.0, R=R_hand)
    path += straight_path(path[-1][:3, 3], path[-1][:3, 3] + [-0.2, -0.3, 0.1], 0.3, hold_s=0.5, R=R_hand)
    n = len(path)
    trigger = np.zeros(n, bool)
    trigger[n - 40 : n - 20] = True  # click in post-grasping: press then release -> let go
    ctl = SharedController(SigmoidSlerpPolicy(), [GraspTarget(1, "bottle", T_g)])
    outs = run_reach(ctl, path, trigger=trigger)
    states = [o.state for o in outs]
    order = [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]]
    assert order == [
        ControlState.INITIAL,
        ControlState.ASSISTANCE,
        ControlState.GRASPING,
        ControlState.POST_GRASPING,
        ControlState.INITIAL,
    ]
    # the automatic grasp reached the true grasp pose and closed there
    closing = [o for o in outs if o.phase is not None and o.phase.value == "closing"]
    assert closing and np.allclose(closing[0].T_base_ee_cmd, T_g)
    assert ctl.completed == ["bottle"]
    # Invariant: per tick the command moves at most a bound. Hand: 5 mm/tick at 0.5 m/s; the blend
    # can add dalpha/dD * D * |v| <= sigma/4/(s1-s0) ~ 1.3 |v|; automatic segments: min-jerk peak
    # 1.875 x 0.15 m/s = 2.8 mm/tick. Bound: 12 mm and 0.05 rad per tick, also at every transition.
    cmds = np.stack([o.T_base_ee_cmd for o in outs])
    dp = np.linalg.norm(np.diff(cmds[:, :3, 3], axis=0), axis=1)
    dr = [rotation_angle(cmds[i, :3, :3], cmds[i + 1, :3, :3]) for i in range(n - 1)]
    assert dp.max() < 0.012, dp.max()
    assert max(dr) < 0.05, max(dr)
    alphas = np.array([o.alpha for o in outs])
    assert np.all((alphas >= 0) & (alphas <= 1))


@pytest.mark.parametrize("held_off_m", [0.10, 0.01])
def test_a_release_with_the_arm_held_off_re_anchors_where_the_arm_is(held_off_m):
    """The guard holds the arm 10 cm above the operator's command while it carries the object
    (pressed into the box's contents): let go, the command becomes the arm's pose and the
    mapping is re-anchored there, so the freed arm does not drop the 10 cm at the IK's speed
    bound. 1 cm off (a normal release) is the plain let-go."""
    T_g = grasp_pose()
    pre = translate_along_approach(T_g, -0.12)[:3, 3]
    start = pre + np.array([-0.45, -0.05, 0.10])
    R_hand = Rotation.from_euler("xyz", [0.2, -0.1, 0.3]).as_matrix()
    path = straight_path(start, pre + [-0.05, 0, 0.0], 0.5, hold_s=6.0, R=R_hand)
    path += straight_path(path[-1][:3, 3], path[-1][:3, 3] + [-0.2, -0.3, 0.1], 0.3, hold_s=0.5, R=R_hand)
    n = len(path)
    trigger = np.zeros(n, bool)
    trigger[n - 40 : n - 20] = True

    def arm_pose(out):
        T = out.T_base_ee_cmd.copy()
        if out.state == ControlState.POST_GRASPING:
            T[2, 3] += held_off_m
        return T

    ctl = SharedController(SigmoidSlerpPolicy(), [GraspTarget(1, "bottle", T_g)])
    outs = run_reach(ctl, path, trigger=trigger, arm_pose=arm_pose)
    k = next(
        i
        for i in range(1, n)
        if outs[i - 1].state == ControlState.POST_GRASPING and outs[i].state == ControlState.INITIAL
    )
    released = outs[k]
    assert ctl.completed == ["bottle"]
    texts = [e.text for o in outs for e in o.events if e.kind == "transition" and e.to_state == "initial"]
    if held_off_m > ControllerConfig().release_reanchor_m:
        assert released.reanchor and "re-anchored where the arm is" in texts[-1]
        np.testing.assert_allclose(
            released.T_base_ee_cmd[:3, 3], outs[k - 1].T_base_ee_cmd[:3, 3] + [0, 0, held_off_m]
        )
        # From there the command goes on from the arm's pose, without the drop.
        step = np.linalg.norm(np.diff([o.T_base_ee_cmd[:3, 3] for o in outs[k : k + 20]], axis=0), axis=1)
        assert step.max() < 0.012
    else:
        assert not released.reanchor and texts[-1] == "trigger released: bottle let go"
        np.testing.assert_allclose(released.T_base_ee_cmd, outs[k - 1].T_base_ee_cmd, atol=0.012)


def test_direct_policy_is_exactly_direct_teleoperation():
    rng = np.random.default_rng(5)
    T_g = grasp_pose()
    ctl = SharedController(DirectPolicy(), [GraspTarget(1, "bottle", T_g)])
    p = translate_along_approach(T_g, -0.12)[:3, 3] + [-0.3, 0, 0]
    for k in range(300):
        p = p + rng.normal(scale=0.004, size=3) + [0.002, 0, 0]  # walks straight through the target
        T = make_pose(Rotation.from_rotvec(rng.normal(scale=0.3, size=3)).as_matrix(), p)
        trig = bool(rng.random() < 0.3)
        out = ctl.update(ControlInput(k * DT, T, trigger=trig, select=1 if k == 0 else None))
        assert out.state == ControlState.INITIAL and out.alpha == 1.0
        np.testing.assert_array_equal(out.T_base_ee_cmd, T)
        assert out.gripper_close == trig and not out.reanchor


def test_infeasible_target_keeps_direct_control():
    ctl = SharedController(SigmoidSlerpPolicy(), [GraspTarget(1, "bottle", None, "no reachable grasp")])
    pre = grasp_pose()[:3, 3] - [0.12, 0, 0]
    out = ctl.update(ControlInput(0.0, make_pose(np.eye(3), pre), select=1))
    assert out.state == ControlState.INITIAL
    assert any("no feasible grasp" in e.text for e in out.events)
    np.testing.assert_array_equal(out.T_base_ee_cmd[:3, 3], pre)


def test_tracking_loss_in_assistance_holds_the_command():
    T_g = grasp_pose()
    pre = translate_along_approach(T_g, -0.12)[:3, 3]
    ctl = SharedController(SigmoidSlerpPolicy(), [GraspTarget(1, "bottle", T_g)])
    T = make_pose(np.eye(3), pre + [-0.2, 0, 0])
    held = ctl.update(ControlInput(0.0, T, select=1))
    assert held.state == ControlState.ASSISTANCE
    for k in range(1, 50):  # the hand (filter) drifts into the grasp radius while tracking is lost
        T_lost = make_pose(np.eye(3), pre + [-0.2 + 0.004 * k, 0, 0])
        out = ctl.update(ControlInput(k * DT, T_lost, tracking_ok=False))
        assert out.state == ControlState.ASSISTANCE
        np.testing.assert_array_equal(out.T_base_ee_cmd, held.T_base_ee_cmd)


def test_abort_button_hands_back_without_jump_and_does_not_reengage():
    T_g = grasp_pose()
    pre = translate_along_approach(T_g, -0.12)[:3, 3]
    ctl = SharedController(SigmoidSlerpPolicy(), [GraspTarget(1, "bottle", T_g)])
    T = make_pose(np.eye(3), pre + [-0.15, 0.05, 0])
    first = ctl.update(ControlInput(0.0, T, select=1))
    out = ctl.update(ControlInput(DT, T, abort=True))
    assert out.state == ControlState.INITIAL and out.reanchor
    np.testing.assert_allclose(out.T_base_ee_cmd, first.T_base_ee_cmd)  # held, not snapped to the hand
    out = ctl.update(ControlInput(2 * DT, T))
    assert out.state == ControlState.INITIAL  # no re-engagement while still inside the radius
    far = make_pose(np.eye(3), pre + [-0.35, 0, 0])
    ctl.update(ControlInput(3 * DT, far))
    assert ctl.update(ControlInput(4 * DT, T)).state == ControlState.ASSISTANCE


def test_trigger_far_from_target_is_a_direct_gripper_command():
    T_g = grasp_pose()
    ctl = SharedController(SigmoidSlerpPolicy(), [GraspTarget(1, "bottle", T_g)])
    far = make_pose(np.eye(3), T_g[:3, 3] + [-0.6, 0, 0.1])
    out = ctl.update(ControlInput(0.0, far, trigger=True, select=1))
    assert out.state == ControlState.INITIAL and out.gripper_close
    assert any("away from any target" in e.text for e in out.events)


def test_invalidated_target_during_grasping_returns_control():
    T_g = grasp_pose()
    pre = translate_along_approach(T_g, -0.12)[:3, 3]
    ctl = SharedController(SigmoidSlerpPolicy(), [GraspTarget(1, "bottle", T_g)])
    T = make_pose(np.eye(3), pre + [-0.1, 0, 0])
    ctl.update(ControlInput(0.0, T, select=1))
    out = ctl.update(ControlInput(DT, T))
    assert out.state == ControlState.GRASPING
    ctl.invalidate_target(1, "object knocked over")
    out = ctl.update(ControlInput(2 * DT, T))
    assert out.state == ControlState.INITIAL and out.reanchor and not out.gripper_close


def test_bad_inputs():
    with pytest.raises(ConfigError, match="unique"):
        SharedController(DirectPolicy(), [GraspTarget(1, "a", None), GraspTarget(1, "b", None)])
    ctl = SharedController(DirectPolicy(), [])
    bad = np.eye(4)
    bad[0, 0] = np.nan
    with pytest.raises(InputError):
        ctl.update(ControlInput(0.0, bad))
    with pytest.raises(ConfigError):
        ControllerConfig(grasp_radius_m=0.5).validate()


def test_engaging_inside_the_radius_ramps_the_authority():
    """Selecting a target with the hand already near it must not make the command jump."""
    T_g = grasp_pose()
    pre = translate_along_approach(T_g, -0.12)[:3, 3]
    ctl = SharedController(SigmoidSlerpPolicy(), [GraspTarget(1, "bottle", T_g)])
    T = make_pose(np.eye(3), pre + [-0.16, 0.0, 0.0])  # alpha(0.16 m) is about 0.55
    outs = [ctl.update(ControlInput(k * DT, T, select=1 if k == 5 else None)) for k in range(60)]
    p = np.stack([o.T_base_ee_cmd[:3, 3] for o in outs])
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    rate = ControllerConfig().max_authority_rate_per_s
    assert steps.max() <= rate * DT * 0.16 + 1e-12  # |d alpha| * |p_h - p_g| per tick
    assert outs[-1].alpha == pytest.approx(SigmoidSlerpPolicy().authority(0.16))  # then the sigmoid's value


def test_symmetric_grasp_variant_nearer_the_hand_is_used():
    T_g = grasp_pose()
    flipped_hand = T_g.copy()
    flipped_hand[:3, 1:3] *= -1  # the hand holds the gripper upside down relative to the grasp
    pre = translate_along_approach(T_g, -0.12)[:3, 3]
    flipped_hand[:3, 3] = pre + [-0.05, 0, 0]
    ctl = SharedController(SigmoidSlerpPolicy(), [GraspTarget(1, "bottle", T_g)])
    out = ctl.update(ControlInput(0.0, flipped_hand, select=1))
    assert out.state == ControlState.GRASPING or out.state == ControlState.ASSISTANCE
    # Blending towards the half-turned variant keeps the hand's orientation: no rotation at all.
    np.testing.assert_allclose(out.T_base_ee_cmd[:3, :3], flipped_hand[:3, :3], atol=1e-9)
    no_sym = SharedController(
        SigmoidSlerpPolicy(), [GraspTarget(1, "bottle", T_g, symmetric_about_approach=False)]
    )
    for k in range(100):
        out = no_sym.update(ControlInput(k * DT, flipped_hand, select=1 if k == 0 else None))
    assert rotation_angle(out.T_base_ee_cmd[:3, :3], flipped_hand[:3, :3]) > 0.1


def test_the_half_turned_variant_needs_its_own_arm_solution():
    """A grasp selected with an arm configuration flips only if the flipped variant has one too,
    and the IK is then steered towards that variant's configuration, not the other's."""
    T_g = grasp_pose()
    flipped_hand = T_g.copy()
    flipped_hand[:3, 1:3] *= -1
    flipped_hand[:3, 3] = translate_along_approach(T_g, -0.12)[:3, 3] + [-0.05, 0, 0]
    q_g, q_flip = np.full(7, 0.1), np.full(7, -0.2)
    unplanned = SharedController(SigmoidSlerpPolicy(), [GraspTarget(1, "bottle", T_g, q_grasp=q_g)])
    out = unplanned.update(ControlInput(0.0, flipped_hand, select=1))
    assert out.state in (ControlState.ASSISTANCE, ControlState.GRASPING)
    np.testing.assert_array_equal(out.q_posture, q_g)
    for k in range(1, 100):
        out = unplanned.update(ControlInput(k * DT, flipped_hand))
    assert rotation_angle(out.T_base_ee_cmd[:3, :3], flipped_hand[:3, :3]) > 0.1  # towards T_g
    planned = SharedController(
        SigmoidSlerpPolicy(), [GraspTarget(1, "bottle", T_g, q_grasp=q_g, q_grasp_flipped=q_flip)]
    )
    out = planned.update(ControlInput(0.0, flipped_hand, select=1))
    np.testing.assert_array_equal(out.q_posture, q_flip)
    np.testing.assert_allclose(out.T_base_ee_cmd[:3, :3], flipped_hand[:3, :3], atol=1e-9)


def test_a_grasp_that_closes_on_nothing_returns_control():
    T_g = grasp_pose()
    pre = translate_along_approach(T_g, -0.12)[:3, 3]
    ctl = SharedController(SigmoidSlerpPolicy(), [GraspTarget(1, "bottle", T_g)])
    T = make_pose(np.eye(3), pre + [-0.05, 0, 0])
    out = ctl.update(ControlInput(0.0, T, select=1))
    k = 1
    while out.phase is None or out.phase.value != "closing":  # drive through the approach
        out = ctl.update(ControlInput(k * DT, T))
        k += 1
        assert k < 1000
    out = ctl.update(ControlInput(k * DT, T), RobotFeedback(gripper_closed=True, gripper_opening_m=0.002))
    assert out.state == ControlState.INITIAL and out.reanchor and not out.gripper_close
    assert any("grasp failed" in e.text for e in out.events)
    # on a bottle the fingers stop at its width: the grasp goes on to the lift
    ctl2 = SharedController(SigmoidSlerpPolicy(), [GraspTarget(1, "bottle", T_g)])
    out = ctl2.update(ControlInput(0.0, T, select=1))
    k = 1
    while out.phase is None or out.phase.value != "closing":
        out = ctl2.update(ControlInput(k * DT, T))
        k += 1
    out = ctl2.update(ControlInput(k * DT, T), RobotFeedback(gripper_closed=True, gripper_opening_m=0.06))
    assert out.state == ControlState.GRASPING and out.phase.value == "lifting"


def test_a_hand_turned_away_at_the_pre_grasp_does_not_go_in():
    """The measured hand reaches p_g turned 0.6 rad about its binormal: the robot does not move in
    (a finger would push the bottle) and hands control back after the reach timeout."""
    T_g = grasp_pose()
    pre = translate_along_approach(T_g, -0.12)
    T_hand = make_pose(pre[:3, :3], pre[:3, 3] + [-0.05, 0, 0])
    ctl = SharedController(SigmoidSlerpPolicy(), [GraspTarget(1, "bottle", T_g)])
    turned = pre.copy()
    turned[:3, :3] = pre[:3, :3] @ Rotation.from_rotvec([0.0, 0.0, 0.6]).as_matrix()
    outs = []
    for k in range(1000):
        fb = RobotFeedback(T_base_ee=turned)
        outs.append(ctl.update(ControlInput(k * DT, T_hand, select=1 if k == 0 else None), fb))
        if outs[-1].state == ControlState.INITIAL and k > 0:
            break
    phases = {o.phase for o in outs}
    assert GraspPhase.TO_PREGRASP in phases and GraspPhase.TO_GRASP not in phases
    assert outs[-1].state == ControlState.INITIAL
    assert any("cannot align with the pre-grasp" in e.text for o in outs for e in o.events)
    # Aligned within the pre-grasp tolerance (0.2 rad here), it goes in.
    ctl = SharedController(SigmoidSlerpPolicy(), [GraspTarget(1, "bottle", T_g)])
    nearly = pre.copy()
    nearly[:3, :3] = pre[:3, :3] @ Rotation.from_rotvec([0.0, 0.0, 0.2]).as_matrix()
    phases = {
        ctl.update(
            ControlInput(k * DT, T_hand, select=1 if k == 0 else None), RobotFeedback(T_base_ee=nearly)
        ).phase
        for k in range(400)
    }
    assert GraspPhase.TO_GRASP in phases
