"""SimulatedOperator working with shared control, in closed loop with the real SharedController.

The plant is a perfect robot at 100 Hz: the commanded end-effector pose is the actual pose, the
motion mapping is re-anchored whenever the controller asks, and the gripper reports "closed"
0.5 s after it was told to close.
"""

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sharedgrasp.control.policies import DirectPolicy, SigmoidSlerpPolicy
from sharedgrasp.control.shared_control import SharedController
from sharedgrasp.errors import InputError
from sharedgrasp.messages import ControlInput, ControlState, GraspTarget, RobotFeedback
from sharedgrasp.teleop.display_perception import DisplayPerception
from sharedgrasp.teleop.mapping import MappingConfig, MotionMapper
from sharedgrasp.teleop.operator import (
    ControlView,
    OperatorParams,
    PerceptionParams,
    SimulatedOperator,
    pick_and_place_goals,
)
from sharedgrasp.teleop.shared_response import carry_goal

RATE_HZ = 100.0
# The operator's own plan lifts as high as the controller's automatic lift (as the pipeline sets it).
from sharedgrasp.control.shared_control import ControllerConfig  # noqa: E402

LIFT_M = ControllerConfig().lift_height_m
P_VIEW = np.array([0.1, 0.0, 1.3])
P_HAND0 = np.array([0.0, 1.0, -0.3])
P_GRASP = np.array([0.74, -0.07, 0.85])  # the bottle's axis passes through it (paper IV.A)
P_OBJECT = P_GRASP - [0.0, 0.0, 0.10]  # a point on the axis, 10 cm below the grasp
P_DROP = np.array([0.5, 0.3, 0.95])
CLOSE_TIME_S = 0.5


def pose(p, R=None) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.eye(3) if R is None else R
    T[:3, 3] = p
    return T


T_HOME = pose([0.55, -0.2, 0.75])
T_OPERATOR_GRASP = pose(P_GRASP)  # the operator's horizontal front grasp, approach +x


ROBOT_GRASP_DROP_M = 0.06  # the robot holds the bottle 6 cm lower than the operator would


def robot_grasp(yaw_deg: float) -> np.ndarray:
    """The robot's grasp of the same bottle, approaching from ``yaw_deg`` about the bottle's axis."""
    R = Rotation.from_euler("z", yaw_deg, degrees=True).as_matrix()
    return pose(P_GRASP - [0.0, 0.0, ROBOT_GRASP_DROP_M], R)


class Plant:
    """A perfect robot under the real shared controller."""

    def __init__(self, policy, target: GraspTarget, mapper: MotionMapper):
        self.controller = SharedController(policy, [target])
        self.mapper = mapper
        self.T_ee = T_HOME.copy()
        self.T_hand = T_HOME.copy()
        self.t_close: float | None = None
        self.ticks: list[dict] = []
        self.transitions: list[tuple[float, str, str, str]] = []
        self.on_tick = None  # optional hook(plant, t) before each update
        self.tracking_lost = False  # forced loss of tracking (set by a hook)
        self.trigger_lost = False  # the trigger never reaches the controller (set by a hook)

    def observe(self, t_s: float) -> np.ndarray:
        return self.T_ee

    def view(self, t_s: float) -> ControlView:
        return ControlView.of(self.controller)

    def opening_m(self, t_s: float) -> float:
        """The finger gap: shut on a 6.5 cm bottle while told to close, else fully open."""
        return 0.065 if self.t_close is not None else 0.09

    def step(self, t_s: float, sample) -> None:
        if self.on_tick is not None:
            self.on_tick(self, t_s)
        tracking_ok = sample.tracking_valid and not self.tracking_lost
        if tracking_ok:
            self.T_hand = self.mapper.map(sample.p_tracker_controller, sample.q_tracker_controller)
        closed = self.t_close is not None and t_s - self.t_close >= CLOSE_TIME_S
        state_before = self.controller.state
        out = self.controller.update(
            ControlInput(
                t_s,
                self.T_hand,
                tracking_ok=tracking_ok,
                trigger=sample.trigger > 0.5 and not self.trigger_lost,
                select=sample.select,
                abort=sample.grip_button,
            ),
            RobotFeedback(gripper_closed=closed),
        )
        if out.reanchor:
            self.mapper.anchor(out.T_base_ee_cmd, sample.p_tracker_controller, sample.q_tracker_controller)
        self.T_ee = out.T_base_ee_cmd
        self.R_ee = self.T_ee[:3, :3].copy()
        if out.gripper_close and self.t_close is None:
            self.t_close = t_s
        elif not out.gripper_close:
            self.t_close = None
        self.transitions += [(e.t_s, e.from_state, e.to_state, e.text) for e in out.events if e.to_state]
        self.ticks.append(
            {
                "t": t_s,
                "state_before": state_before.value,
                "state": out.state.value,
                "gripper_close": out.gripper_close,
                "p_ee": self.T_ee[:3, 3].copy(),
                "p_hand_base": self.T_hand[:3, 3].copy(),
                "sample": sample,
            }
        )


@dataclasses.dataclass
class Run:
    op: SimulatedOperator
    plant: Plant
    hand: np.ndarray  # true hand position per tick, (N, 3)

    def samples(self) -> list:
        out = []
        for tick in self.plant.ticks:
            s = tick["sample"]
            if not out or s.t_s != out[-1].t_s:
                out.append(s)
        return out

    def column(self, key):
        return [tick[key] for tick in self.plant.ticks]

    def events(self, kind):
        return [e for e in self.op.events if e.kind == kind]


def run(
    target: GraspTarget,
    *,
    policy=None,
    seed=0,
    view=True,
    params=None,
    on_tick=None,
    observe_control=None,
    see_gripper=False,
    t_end=60.0,
) -> Run:
    mapper = MotionMapper.from_config(MappingConfig())
    mapper.anchor(T_HOME, P_HAND0)
    _, q0 = mapper.inverse(T_HOME)
    plant = Plant(policy or SigmoidSlerpPolicy(), target, mapper)
    plant.on_tick = on_tick
    goals = pick_and_place_goals(T_OPERATOR_GRASP, P_DROP, T_HOME, lift_m=LIFT_M, select=1)
    op = SimulatedOperator(
        goals,
        plant.observe,
        mapper,
        p_tracker_hand_start=P_HAND0,
        q_tracker_hand_start=q0,
        p_base_view=P_VIEW,
        params=params,
        seed=seed,
        observe_control=observe_control or (plant.view if view else None),
        observe_gripper=plant.opening_m if see_gripper else None,
    )
    hand = []
    for k in range(int(t_end * RATE_HZ)):
        t = k / RATE_HZ
        sample = op.read(t)
        plant.step(t, sample)
        hand.append(op.hand_pose(t)[0])
        if op.done:
            break
    return Run(op, plant, np.array(hand))


@pytest.fixture(scope="module")
def sc_runs() -> dict[str, Run]:
    # 40 deg: the robot's pre-grasp is 8 cm from the operator's, so the hand passes within 12 cm
    # during its reach; 70 deg: 14 cm apart, the reach ends in assistance and the operator clicks.
    return {
        "radius": run(GraspTarget(1, "bottle", robot_grasp(40.0)), seed=1),
        "trigger": run(GraspTarget(1, "bottle", robot_grasp(70.0)), seed=1),
    }


def pregrasp_gap_m(yaw_deg: float) -> float:
    T = robot_grasp(yaw_deg)
    return float(np.linalg.norm((T[:3, 3] - 0.12 * T[:3, 0]) - (P_GRASP - 0.12 * np.array([1.0, 0, 0]))))


def test_the_two_geometries_are_the_intended_cases():
    assert pregrasp_gap_m(40.0) < 0.12 < pregrasp_gap_m(70.0) < 0.30


@pytest.mark.parametrize("case", ["radius", "trigger"])
def test_pick_robot_grasp_hand_back_release_over_the_box_and_home(sc_runs, case):
    r = sc_runs[case]
    assert r.op.done and r.plant.controller.completed == ["bottle"]
    path = [(a, b) for _, a, b, _ in r.plant.transitions]
    assert path == [
        ("initial", "assistance"),
        ("assistance", "grasping"),
        ("grasping", "post_grasping"),
        ("post_grasping", "initial"),
    ]
    why = r.plant.transitions[1][3]
    assert ("trigger pressed" in why) if case == "trigger" else ("within 0.12" in why)
    assert len(r.events("grasp_request")) == (1 if case == "trigger" else 0)
    assert [e.detail.split(":")[0] for e in r.events("skipped")] == ["pre-grasp", "grasp", "lift"]
    assert not r.events("abort") and not r.events("gave_up")

    # At the release the bottle, held by the robot's (lower) grasp, is where the operator's own
    # plan would have put it: over the box (the absolute drop pose would be 6 cm too low). Error:
    # the goal tolerance plus two independent perception errors (at hand-back and on the last
    # look), 4 SD together, plus tremor and tracker noise.
    t_release = r.plant.transitions[3][0]
    i = round(t_release * RATE_HZ)
    T_rg = r.plant.controller.targets[1].T_base_grasp
    p_object_in_ee = T_rg[:3, :3].T @ (P_OBJECT - T_rg[:3, 3])
    R_ee = Rotation.from_matrix(T_rg[:3, :3])  # the carry keeps the robot's grasp orientation
    p_object = r.plant.ticks[i]["p_ee"] + R_ee.apply(p_object_in_ee)
    p_expected = P_DROP + (P_OBJECT - P_GRASP)  # own plan: its grasp at the drop point
    pp = PerceptionParams()
    sd = math.hypot(
        pp.depth_sd_m(np.linalg.norm(P_DROP - P_VIEW), "stereo"), math.sqrt(2) * pp.across_view_sd_m
    )
    assert np.linalg.norm(p_object - p_expected) < 0.01 + 4 * math.sqrt(2) * sd + 2e-3
    # And home at the end.
    assert np.linalg.norm(r.plant.ticks[-1]["p_ee"] - T_HOME[:3, 3]) < 0.01 + 4 * sd + 2e-3


@pytest.mark.parametrize("case", ["radius", "trigger"])
def test_no_trigger_press_or_abort_while_the_robot_grasps(sc_runs, case):
    r = sc_runs[case]
    states = r.column("state")
    trig = np.array([tick["sample"].trigger > 0.5 for tick in r.plant.ticks])
    grasping = np.array([s == "grasping" for s in states])
    rises = np.flatnonzero(trig[1:] & ~trig[:-1]) + 1
    assert grasping.sum() > 2 * RATE_HZ  # the automatic grasp took seconds
    # The click that started the grasp rose in assistance; no rise during the grasp.
    assert not any(grasping[k] and r.column("state_before")[k] == "grasping" for k in rises)
    assert not any(tick["sample"].grip_button for tick in r.plant.ticks)


@pytest.mark.parametrize("case", ["radius", "trigger"])
def test_the_hand_is_held_still_while_the_robot_is_in_control(sc_runs, case):
    r = sc_runs[case]
    t = np.array(r.column("t"))
    (yielded,) = r.events("yield")
    (handed_back,) = r.events("hand_back")
    moves = [e for e in r.events("submovement") if e.t_s < yielded.t_s]
    # A sub-movement under way at the takeover runs to its end (it was programmed before).
    last = moves[-1]
    duration = float(last.detail.split(" in ")[1].rstrip(" s"))
    t_still = max(yielded.t_s, last.t_s + duration)
    assert not [e for e in r.events("submovement") if yielded.t_s <= e.t_s <= handed_back.t_s]
    window = (t >= t_still + 0.03) & (t <= handed_back.t_s)  # + tracker latency
    assert window.sum() > RATE_HZ  # more than a second of robot control
    hand = r.hand[window]
    assert np.array_equal(hand, np.repeat(hand[:1], len(hand), axis=0))  # the hand holds still
    reported = np.array([tick["sample"].p_tracker_controller for tick in np.array(r.plant.ticks)[window]])
    valid = np.array([tick["sample"].tracking_valid for tick in np.array(r.plant.ticks)[window]])
    # What the tracker reports moves by tremor (0.1 mm RMS) and white noise (0.5 mm per axis) only.
    assert np.linalg.norm(reported[valid] - hand[0], axis=1).max() < 4e-3
    # During the whole automatic grasp the mapped hand stays inside the 0.3 m abort radius.
    grasping = np.array([s == "grasping" for s in r.column("state")])
    T_rg = r.plant.controller.targets[1].T_base_grasp
    p_pregrasp = T_rg[:3, 3] - 0.12 * T_rg[:3, 0]
    d = np.linalg.norm(np.array(r.column("p_hand_base"))[grasping] - p_pregrasp, axis=1)
    assert d.max() < 0.3


def test_same_seed_same_samples_different_seed_different():
    target = GraspTarget(1, "bottle", robot_grasp(70.0))
    a, b, c = (run(target, seed=s, t_end=6.0) for s in (5, 5, 6))
    pa, pb, pc = (np.array([s.p_tracker_controller for s in x.samples()]) for x in (a, b, c))
    assert len(pa) == len(pb) and np.array_equal(pa, pb)
    assert [s.trigger for s in a.samples()] == [s.trigger for s in b.samples()]
    n = min(len(pa), len(pc))
    assert not np.allclose(pa[:n], pc[:n])


def test_direct_policy_with_the_overlay_is_bit_identical_to_direct_teleoperation():
    target = GraspTarget(1, "bottle", robot_grasp(40.0))
    with_view = run(target, policy=DirectPolicy(), seed=2)
    without = run(target, policy=DirectPolicy(), seed=2, view=False)
    assert with_view.op.done and without.op.done
    assert set(with_view.column("state")) == {"initial"}
    a, b = with_view.samples(), without.samples()
    assert len(a) == len(b)
    for field in ("p_tracker_controller", "q_tracker_controller"):
        assert np.array_equal([getattr(s, field) for s in a], [getattr(s, field) for s in b])
    for field in ("t_s", "trigger", "select", "grip_button", "tracking_valid"):
        assert [getattr(s, field) for s in a] == [getattr(s, field) for s in b]
    assert [(e.t_s, e.kind, e.detail) for e in with_view.op.events] == [
        (e.t_s, e.kind, e.detail) for e in without.op.events
    ]


def test_a_target_without_feasible_grasp_is_picked_directly():
    r = run(GraspTarget(1, "bottle", None, "no IK solution"), seed=3)
    assert r.op.done and set(r.column("state")) == {"initial"}
    assert [e.goal for e in r.events("reached")] == [0, 1, 2, 3, 4]  # every own goal, itself
    assert not (r.events("yield") or r.events("grasp_request") or r.events("take_over"))
    # Direct gripper: the trigger held from the grasp to the release over the box.
    (close,), (release,) = ([e for e in r.events("trigger") if e.detail == d] for d in ("close", "open"))
    t = np.array(r.column("t"))
    closed = np.array(r.column("gripper_close"))
    assert closed[(t > close.t_s + 0.1) & (t < release.t_s)].all()
    assert not closed[t > release.t_s + 0.1].any()


def test_a_stuck_assistance_is_aborted_with_the_button_and_picked_directly():
    """An overlay that shows assistance forever (the robot never takes over the trigger)."""
    r = run(
        GraspTarget(1, "bottle", None, "unused"),
        seed=4,
        observe_control=lambda t: ControlView("assistance", 1, False),
    )
    params = OperatorParams()
    assert len(r.events("grasp_request")) == params.max_grasp_requests
    (abort,) = r.events("abort")
    grip = [tick["t"] for tick in r.plant.ticks if tick["sample"].grip_button]
    assert grip and abort.t_s - 0.02 <= grip[0] <= abort.t_s + 0.02
    assert max(grip) - min(grip) <= params.trigger_ramp_s + params.click_hold_s + 0.02
    # Then its own direct pick: every goal reached by the operator itself.
    assert r.op.done and [e.goal for e in r.events("reached")] == [0, 1, 2, 3, 4]
    assert [e.detail for e in r.events("trigger")] == ["close", "open"]


@pytest.mark.parametrize("during", ["assistance", "grasping"])
def test_a_target_knocked_over_is_then_picked_directly(during):
    """The object is knocked over 0.3 s into ``during``: the target loses its grasp."""

    def knock_over(plant, t):
        c = plant.controller
        if c.state.value == during and c.targets[1].feasible:
            first = next(k["t"] for k in plant.ticks if k["state"] == during)
            if t >= first + 0.3:
                c.invalidate_target(1, "knocked over")

    r = run(GraspTarget(1, "bottle", robot_grasp(70.0)), seed=1, on_tick=knock_over)
    path = [(a, b) for _, a, b, _ in r.plant.transitions]
    fallback = [("initial", "assistance"), ("assistance", "initial")]
    if during == "grasping":
        fallback = [("initial", "assistance"), ("assistance", "grasping"), ("grasping", "initial")]
    assert path == fallback
    assert bool(r.events("yield")) == bool(r.events("resume")) == (during == "grasping")
    assert not r.events("take_over") and not r.events("grasp_request")[1:]
    assert r.op.done and r.plant.controller.state is ControlState.INITIAL
    # Its own pick from where the robot left the arm: (pre-grasp,) grasp, lift, over the box, home.
    reached = [e.goal for e in r.events("reached")]
    assert reached[-4:] == [1, 2, 3, 4]
    assert [e.detail for e in r.events("trigger")] == ["close", "open"]


def test_a_click_lost_while_tracking_is_lost_is_repeated():
    target = GraspTarget(1, "bottle", robot_grasp(70.0))
    (click,) = run(target, seed=1, t_end=4.0).events("grasp_request")
    lost = (click.t_s - 0.05, click.t_s + 0.5)

    def lose_tracking(plant, t):
        plant.tracking_lost = lost[0] <= t < lost[1]

    r = run(target, seed=1, on_tick=lose_tracking)
    clicks = r.events("grasp_request")
    assert [e.t_s for e in clicks][:1] == [click.t_s] and len(clicks) == 2
    assert clicks[1].t_s > lost[1]  # judged again once the overlay still showed assistance
    grasp_start = next(tr for tr in r.plant.transitions if tr[2] == "grasping")
    assert grasp_start[3] == "trigger pressed" and grasp_start[0] > lost[1]
    assert r.op.done and r.plant.controller.completed == ["bottle"]


def release_click_s(r: Run) -> float:
    (click,) = [e for e in r.events("trigger") if e.detail == "open (click)"]
    return click.t_s


@pytest.mark.parametrize("max_clicks", [3, 0])
def test_a_release_click_lost_is_clicked_again_when_the_fingers_stay_shut(max_clicks):
    """The click to let go of the robot's grasp never reaches the controller (as in a device
    stall): the operator sees the fingers still shut on the bottle at
    the end of the dwell and clicks again; with no retries allowed it gives up (the negative
    control: the robot still holds the bottle)."""
    target = GraspTarget(1, "bottle", robot_grasp(70.0))
    clean = run(target, seed=1, see_gripper=True)
    assert clean.op.done and not clean.events("release_missed")  # a click that acts is not repeated
    t_click = release_click_s(clean)
    lost = (t_click - 0.05, t_click + 0.3)

    def lose_trigger(plant, t):
        plant.trigger_lost = lost[0] <= t < lost[1]

    params = dataclasses.replace(OperatorParams(), max_release_clicks=max_clicks)
    r = run(target, seed=1, see_gripper=True, on_tick=lose_trigger, params=params)
    clicks = [e.t_s for e in r.events("trigger") if e.detail == "open (click)"]
    assert clicks[0] == pytest.approx(t_click)
    if max_clicks:
        assert len(r.events("release_missed")) == 1 and len(clicks) == 2 and clicks[1] > lost[1]
        assert r.op.done and r.plant.controller.completed == ["bottle"]
    else:
        assert not r.events("release_missed") and len(clicks) == 1
        assert [e.detail for e in r.events("gave_up")][-1].endswith("did not open after 1 clicks")
        assert r.plant.controller.completed == [] and r.plant.t_close is not None


def test_control_view_is_validated_and_read_from_the_controller():
    assert ControlView(ControlState.GRASPING, 2, True).state == "grasping"
    c = SharedController(SigmoidSlerpPolicy(), [GraspTarget(3, "bottle", robot_grasp(0.0))])
    assert ControlView.of(c) == ControlView("initial", None, False)
    c.update(ControlInput(0.0, T_HOME, select=3))
    T_pregrasp = robot_grasp(0.0)
    T_pregrasp[0, 3] -= 0.12
    c.update(ControlInput(0.01, T_pregrasp))  # the hand at p_g: the robot grasps
    assert ControlView.of(c) == ControlView("grasping", 3, True)
    for kwargs, match in [
        ({"state": "waiting"}, "state"),
        ({"state": "initial", "selected": True}, "selected"),
        ({"state": "initial", "robot_in_control": "yes"}, "robot_in_control"),
    ]:
        with pytest.raises(InputError, match=match):
            ControlView(**kwargs)
    with pytest.raises(InputError, match="ControlView"):
        run(GraspTarget(1, "bottle", None), observe_control=lambda t: "initial", t_end=0.1)
    mapper = MotionMapper.from_config(MappingConfig())
    mapper.anchor(T_HOME, P_HAND0)
    with pytest.raises(InputError, match="callable"):
        SimulatedOperator(
            pick_and_place_goals(T_OPERATOR_GRASP, P_DROP, T_HOME, lift_m=LIFT_M),
            lambda t: T_HOME,
            mapper,
            p_tracker_hand_start=P_HAND0,
            q_tracker_hand_start=[0, 0, 0, 1.0],
            p_base_view=P_VIEW,
            observe_control="initial",
        )


@pytest.mark.parametrize("display", ["stereo", "mono"])
def test_the_carry_goal_is_judged_through_the_display(display):
    """Where the object is carried follows the end-effector as perceived at hand-back."""
    T_ee = robot_grasp(40.0)
    T_ee[2, 3] += 0.15  # lifted
    goals = pick_and_place_goals(T_OPERATOR_GRASP, P_DROP, T_HOME, lift_m=LIFT_M, select=1)
    rng = np.random.default_rng(8)
    seeing = DisplayPerception(PerceptionParams(), display, P_VIEW, rng_pose=rng, rng_gap=rng)
    drop, lift = goals[3].T_base_ee, goals[2].T_base_ee
    p_exact = T_ee[:3, 3] + drop[:3, 3] - lift[:3, 3]
    carried = [carry_goal(goals[3], goals[2], seeing.pose(T_ee)) for _ in range(3000)]
    assert all(g.gripper == "open" and g.select is None for g in carried[:5])
    errors = np.array([g.T_base_ee[:3, 3] - p_exact for g in carried])
    ray = T_ee[:3, 3] - P_VIEW
    u = ray / np.linalg.norm(ray)
    pp = PerceptionParams()
    assert np.std(errors @ u) == pytest.approx(pp.depth_sd_m(np.linalg.norm(ray), display), rel=0.06)
    # The orientation is the robot's grasp (as perceived), not the operator's own.
    angles = [Rotation.from_matrix(g.T_base_ee[:3, :3] @ T_ee[:3, :3].T).magnitude() for g in carried]
    assert np.sqrt(np.mean(np.square(angles)) / 3) == pytest.approx(pp.orientation_sd_rad, rel=0.06)


def test_a_task_without_a_release_goal_ends_at_the_hand_back():
    goals = pick_and_place_goals(T_OPERATOR_GRASP, P_DROP, T_HOME, lift_m=LIFT_M, select=1)[
        :2
    ]  # reach, grasp
    mapper = MotionMapper.from_config(MappingConfig())
    mapper.anchor(T_HOME, P_HAND0)
    _, q0 = mapper.inverse(T_HOME)
    plant = Plant(SigmoidSlerpPolicy(), GraspTarget(1, "bottle", robot_grasp(40.0)), mapper)
    op = SimulatedOperator(
        goals,
        plant.observe,
        mapper,
        p_tracker_hand_start=P_HAND0,
        q_tracker_hand_start=q0,
        p_base_view=P_VIEW,
        seed=1,
        observe_control=plant.view,
    )
    for k in range(int(20 * RATE_HZ)):
        plant.step(k / RATE_HZ, op.read(k / RATE_HZ))
        if op.done:
            break
    assert op.done and plant.controller.state is ControlState.POST_GRASPING
    kinds = [e.kind for e in op.events]
    assert kinds[-4:] == ["skipped", "skipped", "take_over", "done"]


def test_the_carry_goal_is_a_rotation_even_from_a_rounded_observed_pose():
    """Observed poses (float rounding in a simulator or a robot driver) are not exactly orthonormal."""
    T_ee = robot_grasp(40.0)
    T_ee[:3, :3] *= 1.0 + 4e-7  # within the 1e-6 the mapping accepts, but products add up
    goals = pick_and_place_goals(T_OPERATOR_GRASP, P_DROP, T_HOME, lift_m=LIFT_M, select=1)
    R = carry_goal(goals[3], goals[2], T_ee).T_base_ee[:3, :3]
    assert np.abs(R.T @ R - np.eye(3)).max() < 1e-12 and np.linalg.det(R) > 0


@pytest.mark.parametrize("case", ["radius", "trigger"])
def test_after_a_hand_back_home_is_the_home_position_with_the_hand_own_orientation(sc_runs, case):
    r = sc_runs[case]
    (home,) = [e for e in r.events("goal_start") if e.detail.startswith("home")]
    assert "own wrist" in home.detail
    _, q_end = r.op.hand_pose(r.plant.ticks[-1]["t"])
    mapper = MotionMapper.from_config(MappingConfig())
    mapper.anchor(T_HOME, P_HAND0)
    _, q0 = mapper.inverse(T_HOME)
    # The hand is back at its start orientation (within motor and perception noise), not turned
    # by the robot's grasp yaw (40 or 70 deg) as restoring the end-effector's orientation needs.
    assert (Rotation.from_quat(q_end) * Rotation.from_quat(q0).inv()).magnitude() < math.radians(10)
    T_rg = r.plant.controller.targets[1].T_base_grasp
    T_end = pose(r.plant.ticks[-1]["p_ee"], r.plant.R_ee)
    assert (Rotation.from_matrix(T_end[:3, :3] @ T_rg[:3, :3].T)).magnitude() < math.radians(10)
