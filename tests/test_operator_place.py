"""Placing: the operator lowers the held object into the box and lets go only when it is still."""

import math

import numpy as np
import pytest

from sharedgrasp.errors import InputError
from sharedgrasp.sim import Scene, World
from sharedgrasp.teleop.mapping import MappingConfig, MotionMapper
from sharedgrasp.teleop.operator import Goal, OperatorParams, SimulatedOperator
from sharedgrasp.teleop.placing import PlaceView, place_view_in_scene

P_VIEW = np.array([0.1, 0.0, 1.3])
P_HAND0 = np.array([0.0, 1.0, -0.3])
RATE_HZ = 100.0
GRASP_ABOVE_BOTTOM_M = 0.10  # the held object's bottom is 10 cm below the end-effector
FLOOR_Z_M = 0.60  # the box floor
DROP_Z_M = FLOOR_Z_M + GRASP_ABOVE_BOTTOM_M + 0.17  # the release goal: the bottom 17 cm up


def pose(p) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


T_HOME = pose([0.55, -0.2, 0.75])
T_DROP = pose([0.5, 0.3, DROP_Z_M])


class HoldingPlant:
    """A perfect robot holding an object under the end-effector while the trigger is pulled;
    released, the object drops to the box floor and rests there. Its speed is its mean over
    0.1 s (a real arm does not pass on the tracker's sample-to-sample noise)."""

    def __init__(
        self,
        mapper: MotionMapper,
        q_hand0: np.ndarray,
        ledge_z_m: float = -np.inf,
        box_xy_m: tuple[np.ndarray, np.ndarray] | None = None,
        ledge_min_x_m: float = -np.inf,
        free_spot_xy_m: np.ndarray | None = None,
        cap: tuple[np.ndarray, float, float] | None = None,
    ):
        self.mapper = mapper
        self.ledge_z_m = ledge_z_m  # the held object cannot go below this (it rests on a rim) ...
        self.ledge_min_x_m = ledge_min_x_m  # ... where its x is at least this
        self.free_spot_xy_m = free_spot_xy_m  # the view's free space on the box floor, if any
        self.box_xy_m = box_xy_m  # (lo, hi) of the box's inside in x-y; None: everywhere
        self.cap = cap  # (x-y, radius, height above the floor) of an object standing in the box
        self.T = mapper.map(P_HAND0, q_hand0)
        self.held = False
        self.p_object = self.T[:3, 3] - [0.0, 0.0, GRASP_ABOVE_BOTTOM_M]  # bottom centre
        self.v_object = np.zeros(3)
        self._history = [self.p_object.copy()] * 10
        self.release: tuple[float, float, float] | None = None  # (t, true gap, object speed)
        self.released_over_box: bool | None = None
        self.released_on_cap: bool | None = None
        self.z_after_release: list[float] = []
        self.path: list[np.ndarray] = []  # the object's bottom centre, every sample

    def observe(self, t_s: float) -> np.ndarray:
        return self.T

    def place(self, t_s: float) -> PlaceView:
        to_centre = None
        if self.box_xy_m is not None and not self.over_box():
            to_centre = (self.box_xy_m[0] + self.box_xy_m[1]) / 2 - self.p_object[:2]
        to_free = None if self.free_spot_xy_m is None else self.free_spot_xy_m - self.p_object[:2]
        support_z, on_cap = self.support_z_m()
        gap_m = float(self.p_object[2] - support_z)
        return PlaceView(gap_m, float(np.linalg.norm(self.v_object)), to_centre, to_free, 0.0, on_cap)

    def support_z_m(self) -> tuple[float, bool]:
        """The surface under the held object (the floor, or the cap under it) and whether it is
        the cap: the held object (radius 3 cm) over the cap when their discs overlap."""
        if self.cap is not None and np.linalg.norm(self.p_object[:2] - self.cap[0]) < self.cap[1] + 0.03:
            return FLOOR_Z_M + self.cap[2], True
        return FLOOR_Z_M, False

    def over_box(self) -> bool:
        lo, hi = self.box_xy_m if self.box_xy_m is not None else (-np.inf, np.inf)
        return bool(np.all(self.p_object[:2] >= lo) and np.all(self.p_object[:2] <= hi))

    def feed(self, sample) -> None:
        if sample.tracking_valid:
            self.T = self.mapper.map(sample.p_tracker_controller, sample.q_tracker_controller)
        if sample.trigger > 0.5:
            self.held = True
        elif self.held:
            self.held = False
            self.release = (
                sample.t_s,
                float(self.p_object[2] - FLOOR_Z_M),
                float(np.linalg.norm(self.v_object)),
            )
            self.released_on_cap = self.support_z_m()[1]
            self.released_over_box = self.over_box()
        if self.held:
            self.p_object = self.T[:3, 3] - [0.0, 0.0, GRASP_ABOVE_BOTTOM_M]
            if self.p_object[0] >= self.ledge_min_x_m:
                self.p_object[2] = max(self.p_object[2], self.ledge_z_m)  # it slips in the fingers
            self.p_object[2] = max(self.p_object[2], self.support_z_m()[0])  # it rests on the cap
        elif self.release is not None:
            self.p_object[2] = FLOOR_Z_M
            self.z_after_release.append(float(self.T[2, 3]))
        self._history = [*self._history[1:], self.p_object.copy()]
        self.path.append(self.p_object.copy())
        self.v_object = (self._history[-1] - self._history[0]) * RATE_HZ / (len(self._history) - 1)


def run(
    seed, *, display="stereo", params=None, place=True, t_end=30.0, ledge_z_m=-np.inf, box_xy_m=None, **plant
):
    mapper = MotionMapper.from_config(MappingConfig())
    mapper.anchor(T_HOME, P_HAND0)
    _, q0 = mapper.inverse(T_HOME)
    plant = HoldingPlant(mapper, q0, ledge_z_m, box_xy_m, **plant)
    goals = [
        Goal(T_HOME, gripper="close", dwell_s=0.5, label="hold"),
        Goal(T_DROP, gripper="open", dwell_s=0.5, label="over box"),
        Goal(T_HOME, new_phase=True, label="home"),
    ]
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
        observe_place=plant.place if place else None,
    )
    for k in range(int(t_end * RATE_HZ)):
        plant.feed(op.read(k / RATE_HZ))
        if op.done:
            break
    return op, plant


def gap_sd_m(params: OperatorParams, display: str) -> float:
    """The SD of the perceived gap at the drop pose: image length and depth difference,
    inverse-variance weighted."""
    ray = T_DROP[:3, 3] - P_VIEW
    dist = float(np.linalg.norm(ray))
    u_z = ray[2] / dist
    pp = params.perception
    sd_depth = pp.depth_sd_m(dist, display)
    return 1.0 / math.sqrt((1 - u_z**2) / pp.across_view_sd_m**2 + u_z**2 / sd_depth**2)


@pytest.mark.parametrize(
    ("display", "seed"), [("stereo", 1), ("stereo", 2), ("stereo", 3), ("mono", 1), ("mono", 2)]
)
def test_the_object_is_let_go_a_few_millimetres_up_and_still(display, seed):
    params = OperatorParams()
    op, plant = run(seed, params=params, display=display, t_end=60.0)
    assert op.done and plant.release is not None
    _, gap_m, speed_m_s = plant.release
    # Released when seen within twice the release gap; the judgement errs by the gap's SD.
    sd = gap_sd_m(params, display)
    assert -4 * sd - params.release_gap_m <= gap_m <= 2 * params.release_gap_m + 4 * sd
    assert gap_m < 0.17 / 4  # far lower than the release goal
    assert speed_m_s <= params.settle_speed_m_s
    kinds = [e.kind for e in op.events]
    assert kinds.index("lowering") < kinds.index("placed") < kinds.index("trigger", kinds.index("placed"))


def test_noiseless_release_is_at_the_release_gap():
    params = OperatorParams().noiseless()
    op, plant = run(0, params=params)
    _, gap_m, speed_m_s = plant.release
    # Lowered by one sub-movement aimed at the release gap, planned from the gap seen once
    # the end-effector is seen settled (its minimum-jerk tail still moves by microns).
    assert gap_m == pytest.approx(params.release_gap_m, abs=1e-5)
    assert [e.kind for e in op.events].count("lowering") == 1
    assert speed_m_s == 0.0


def test_after_letting_go_the_hand_comes_straight_up_out_of_the_box():
    op, plant = run(2)
    labels = [e.detail for e in op.events if e.kind == "goal_start"]
    assert labels.index("out of the box") == labels.index("over box") + 1
    z = np.array(plant.z_after_release)
    assert z.max() > DROP_Z_M - 0.02  # back up near the release goal's height before going home
    assert op.done


def test_without_a_place_view_the_object_is_let_go_at_the_release_goal():
    op, plant = run(1, place=False)
    _, gap_m, _ = plant.release
    assert gap_m == pytest.approx(0.17, abs=0.03)
    assert "lowering" not in [e.kind for e in op.events]


def test_an_object_resting_on_something_is_let_go_once_it_is_seen_not_to_descend():
    """Caught on a rim 8 cm above the floor, the object stops while the hand goes down."""
    ledge_z_m = FLOOR_Z_M + 0.08
    op, plant = run(2, ledge_z_m=ledge_z_m)
    placed = [e for e in op.events if e.kind == "placed"]
    assert len(placed) == 1 and "resting on something" in placed[0].detail
    lowerings = [e for e in op.events if e.kind == "submovement" and "lower" in e.detail]
    assert len(lowerings) == 2  # one lowering, one that it is seen not to follow
    assert plant.release is not None and op.done


def test_an_object_held_up_with_a_gap_under_it_is_moved_to_the_free_space_and_let_go_low():
    """Caught on a rim 8 cm above the floor where x >= 0.47 m (the release goal is at x = 0.5
    m), with the view's free space at x = 0.40 m: the operator does not let go on the rim; it
    lifts, moves over the free space and lowers the object to the floor there."""
    ledge = {"ledge_z_m": FLOOR_Z_M + 0.08, "ledge_min_x_m": 0.47, "free_spot_xy_m": np.array([0.40, 0.30])}
    op, plant = run(2, t_end=60.0, **ledge)
    kinds = [e.kind for e in op.events]
    assert "re-aim" in kinds and kinds.index("re-aim") < kinds.index("placed")
    assert plant.release is not None and op.done
    _, gap_m, _ = plant.release
    assert gap_m < 0.02  # let go low, on the floor's side of the rim
    assert plant.p_object[0] < 0.47
    # Up first, then across: when it leaves the rim's side it is back at the lowering's start
    # height (17 cm above the floor), not dragged sideways at the rim's height.
    path = np.array(plant.path)
    leaves = int(np.argmax(path[:, 0] < 0.47))
    assert path[leaves, 2] > FLOOR_Z_M + 0.15
    # A negative control: without re-aiming it is let go on the rim, 8 cm up.
    op0, plant0 = run(2, t_end=60.0, params=OperatorParams(max_place_reaims=0), **ledge)
    assert "re-aim" not in [e.kind for e in op0.events]
    assert plant0.release[1] == pytest.approx(0.08, abs=0.01)


# The box's inside 10 cm beside the release goal: held there, the object hangs over a wall.
BOX_BESIDE_XY_M = (np.array([0.42, 0.40]), np.array([0.58, 0.56]))


def test_an_object_seen_outside_the_box_is_not_let_go_there_but_moved_over_it():
    op, plant = run(2, box_xy_m=BOX_BESIDE_XY_M, t_end=60.0)
    kinds = [e.kind for e in op.events]
    assert "re-aim" in kinds and kinds.index("re-aim") < kinds.index("placed")
    assert plant.released_over_box is True and op.done
    # Without re-aiming (a negative control) it is let go beside the box.
    op0, plant0 = run(2, box_xy_m=BOX_BESIDE_XY_M, params=OperatorParams(max_place_reaims=0), t_end=60.0)
    assert "re-aim" not in [e.kind for e in op0.events]
    assert plant0.released_over_box is False


def test_an_object_over_another_in_the_box_is_not_let_go_on_its_top_but_moved_to_the_free_space():
    """A bottle's cap 21.5 cm high stands under the release goal (x = 0.5 m), the view's free
    space at x = 0.40 m: the operator, seeing the held object over that object, does not put it
    down on the cap (it would topple); it moves it over the free space and lets it go on the floor."""
    cap = {"cap": (np.array([0.5, 0.3]), 0.0325, 0.215), "free_spot_xy_m": np.array([0.40, 0.30])}
    op, plant = run(2, t_end=60.0, **cap)
    assert any(e.kind == "re-aim" and e.detail.startswith("over an object in the box") for e in op.events)
    assert plant.release is not None and op.done and not plant.released_on_cap
    assert plant.release[1] < 0.02  # on the floor, a few millimetres up
    # A negative control: without re-aiming it is let go on the cap.
    _, plant0 = run(2, t_end=60.0, params=OperatorParams(max_place_reaims=0), **cap)
    assert plant0.released_on_cap


def test_re_aiming_is_bounded():
    """A box of no width, which the object is never over: let go after the retries."""
    point = (np.array([0.5, 0.45]), np.array([0.5, 0.45]))
    op, plant = run(1, box_xy_m=point, params=OperatorParams(max_place_reaims=2), t_end=120.0)
    assert [e.kind for e in op.events].count("re-aim") == 2
    assert plant.release is not None


def test_placing_leaves_every_earlier_draw_unchanged():
    """Everything up to the lowering is the same trajectory with and without the place view."""
    a, _ = run(3, place=True)
    b, _ = run(3, place=False)
    t_lower = next(e.t_s for e in a.events if e.kind == "lowering")
    ea = [e for e in a.events if e.t_s < t_lower]
    eb = [e for e in b.events if e.t_s < t_lower]
    assert ea == eb


def test_place_view_is_validated():
    with pytest.raises(InputError, match="speed_m_s"):
        PlaceView(0.01, -1.0)
    with pytest.raises(InputError, match="gap_m"):
        PlaceView(math.nan, 0.0)
    with pytest.raises(InputError, match="to_box_centre_m"):
        PlaceView(0.01, 0.0, np.array([0.1, math.nan]))
    assert PlaceView(0.01, 0.0).over_box and not PlaceView(0.01, 0.0, [0.1, 0.0]).over_box


def test_place_view_in_a_scene_measures_the_gap_to_the_box_floor_and_to_an_object_below():
    with World() as world:
        scene = Scene.build(world, "multi")
        a, b = list(scene.objects)[:2]
        box = scene.box
        centre = box.center_m
        T = np.eye(4)
        T[:3, 3] = [centre[0], centre[1], box.inner_min_m[2] + 0.03]  # 3 cm above the floor
        scene.set_object_pose(a, T)
        p_ee = scene.object_centroid(a)
        view = place_view_in_scene(scene, p_ee)
        assert view.gap_m == pytest.approx(0.03, abs=1e-6) and view.speed_m_s == 0.0
        assert view.to_free_spot_m is None  # over free floor: nothing to catch on
        assert not view.over_object
        # To cross the box it must rise to 2 cm above the rim (the box is otherwise empty).
        rise = box.inner_max_m[2] + 0.02 - (box.inner_min_m[2] + 0.03)
        assert view.rise_to_clear_m == pytest.approx(rise, abs=1e-6)
        # Another bottle lying under it: the surface is that bottle's top.
        R = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # axis along +x
        T_b = np.eye(4)
        T_b[:3, :3] = R
        radius = scene.objects[b].spec.profile.radius_m
        height = scene.objects[b].spec.profile.height_m
        T_b[:3, 3] = [centre[0] - height / 2, centre[1], box.inner_min_m[2] + radius]
        scene.set_object_pose(b, T_b)
        T[2, 3] = box.inner_min_m[2] + 2 * radius + 0.02
        scene.set_object_pose(a, T)
        view = place_view_in_scene(scene, scene.object_centroid(a))
        assert view.gap_m == pytest.approx(0.02, abs=1e-6) and view.over_object
        # Beside it, its footprint over the edge of the lying bottle's but its centre not: it
        # would not stand on it.
        T[1, 3] = centre[1] + radius + 0.01
        scene.set_object_pose(a, T)
        beside = place_view_in_scene(scene, scene.object_centroid(a))
        assert beside.gap_m == pytest.approx(0.02, abs=1e-6) and not beside.over_object
        T[1, 3] = centre[1]
        scene.set_object_pose(a, T)
        # Nothing within reach of an end-effector far away.
        assert place_view_in_scene(scene, p_ee + [0.0, 0.0, 1.0]) is None
        assert view.over_box
        # Over a wall: the view shows the way to the middle of the box.
        T[:3, 3] = [centre[0], box.inner_min_m[1] - 0.01, box.inner_max_m[2] + 0.05]
        scene.set_object_pose(a, T)
        view = place_view_in_scene(scene, scene.object_centroid(a))
        assert not view.over_box
        assert view.to_box_centre_m == pytest.approx(centre[:2] - scene.object_centroid(a)[:2], abs=0.01)
        # Over the wall it can catch on the rim: the view shows the box's largest free space,
        # beside the bottle lying across the middle, clear of its footprint (a disc around its
        # bounding box's centre) and of the walls.
        spot = scene.object_centroid(a)[:2] + view.to_free_spot_m
        r_a = scene.objects[a].spec.profile.radius_m
        assert np.linalg.norm(spot - centre[:2]) >= height / 2 + r_a - 0.02
        assert np.all(spot - r_a >= box.inner_min_m[:2]) and np.all(spot + r_a <= box.inner_max_m[:2])


def test_an_object_rests_in_the_box_lying_on_top_of_others_not_far_above_or_beside_it():
    with World() as world:
        scene = Scene.build(world, "multi")
        a = next(iter(scene.objects))
        box, profile = scene.box, scene.objects[a].spec.profile
        # Lying across the box on the others: its centroid above the rim.
        R = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
        T = np.eye(4)
        T[:3, :3] = R
        centre = box.center_m
        T[:3, 3] = [centre[0] - profile.height_m / 2, centre[1], box.inner_max_m[2] + 0.02]
        scene.set_object_pose(a, T)
        assert scene.object_centroid(a)[2] > box.inner_max_m[2]
        assert scene.in_box(a)
        # Far above the rim it is not in the box (still carried there).
        T[2, 3] += 0.3
        scene.set_object_pose(a, T)
        assert not scene.in_box(a)
        # Beside the box, on the table: not in it.
        T_out = np.eye(4)
        T_out[:3, 3] = [centre[0], box.inner_min_m[1] - 0.2, scene.table.top_height_m]
        scene.set_object_pose(a, T_out)
        assert not scene.in_box(a)
