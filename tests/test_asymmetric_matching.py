"""6-DoF matching of asymmetric objects against the shipped library, from simulated captures at
known poses: the coarse yaw search (no revolution axis), the size gates and their errors."""

import math

import numpy as np
import pytest

from sharedgrasp.errors import ConfigError
from sharedgrasp.experiments.compensate_eval import orientation_error_deg, yaw_symmetries_deg
from sharedgrasp.perception.library import TemplateLibrary
from sharedgrasp.perception.matching import (
    MatchingConfig,
    TemplateMatcher,
    _PlaneFrame,
    coarse_yaw_poses,
    footprint_diameter_m,
    footprint_width_m,
)

# (object, (x, y) [m], yaw [rad]). The box at yaws near 0 and pi shows its 9 cm face square to
# the head camera: a flat front whose slices the revolution-axis fit turns into a circle of some
# 40 cm radius behind the box (the start every template used to be placed at).
POSES = [
    ("box", (0.70, 0.07), 0.0),
    ("box", (0.72, 0.05), 3.10),
    ("box", (0.74, -0.10), 0.05),
    ("box", (0.70, 0.07), 1.5708),
    ("box", (0.76, -0.05), -0.8),
    ("tool", (0.74, -0.05), 0.3),
    ("tool", (0.76, -0.10), 2.2),
    ("tool", (0.74, -0.02), -1.4),
    ("mug", (0.74, -0.07), 2.5),
]


@pytest.fixture(scope="module")
def library():
    return TemplateLibrary.default()


@pytest.fixture(scope="module")
def captures():
    """Segmented captures of each pose in POSES, one object on the table at a time:
    [(name, points (N, 3), camera (3,), plane (4,), T_base_object true)]."""
    from sharedgrasp.experiments.template_builder import (
        SimCapture,
        TemplateBuildConfig,
        capture_alone,
        capture_segmenter,
    )

    config = TemplateBuildConfig()
    segmenter = capture_segmenter(config)
    out = []
    with SimCapture(config.scene, seed=3) as capture:
        for name, xy, yaw in POSES:
            frame, seg, cluster, T_true = capture_alone(capture, name, xy, yaw, segmenter)
            out.append((name, cluster.points_base, frame.T_base_camera[:3, 3], seg.plane_base, T_true))
    return out


def test_each_asymmetric_object_is_identified_and_posed_against_the_whole_library(library, captures):
    """Against the nine templates: the right one each time, orientation within 5 degrees up to
    the object's own symmetry (the box's half turn), its base centre within 1 cm (measured: 0.5-2
    degrees, 1-5 mm, up to 7 mm for a box face square to the camera, whose position across the
    view only the face's edges fix); the mug only where its handle is in view (at yaw 2.5 it is)."""
    matcher = TemplateMatcher(library)
    for name, points, camera, plane, T_true in captures:
        result = matcher.match(points, camera_position_base=camera, plane_base=plane)
        assert result.matched, (name, result.reason)
        assert result.template_name == name, [(c.template_name, round(c.score, 3)) for c in result.candidates]
        turns = yaw_symmetries_deg(library[name])
        error_deg = orientation_error_deg(result.T_base_object, T_true, turns)
        assert error_deg <= 5.0, (name, error_deg)
        assert np.linalg.norm(result.T_base_object[:3, 3] - T_true[:3, 3]) <= 0.01, name


def test_a_box_square_to_the_camera_does_not_depend_on_the_revolution_axis(library, captures):
    """The box's face-on scan: the axis fit is no start for it (its circle lies far behind the
    box), and the yaw search places the box within millimetres from its facing points alone."""
    from sharedgrasp.perception.axis import estimate_axis

    _, points, camera, plane, T_true = captures[0]
    matcher = TemplateMatcher(TemplateLibrary([library["box"]]))
    scan = matcher._downsample(points)
    try:
        axis = estimate_axis(scan, direction_base=plane[:3])
        # Whatever the circle fit gives, it says nothing about where the box is.
        assert np.linalg.norm(axis.point_base[:2] - T_true[:2, 3]) > 0.02 or axis.radius_m > 0.06
    except Exception:  # no axis at all is as good
        pass
    result = matcher.match(points, camera_position_base=camera, plane_base=plane)
    assert result.matched and result.axis is None  # no symmetric template: no axis fitted
    assert orientation_error_deg(result.T_base_object, T_true, (0.0, 180.0)) <= 3.0
    # Across the view only the face's edges fix the position (measured 1-5 mm).
    assert np.linalg.norm(result.T_base_object[:3, 3] - T_true[:3, 3]) <= 0.01


def test_coarse_yaw_poses_stand_on_the_plane_and_centre_the_facing_points(library, captures):
    name, points, camera, plane, T_true = captures[5]
    frame = _PlaneFrame(np.asarray(plane))
    R, t = coarse_yaw_poses(library[name], points, frame, camera, 36)
    assert R.shape == (36, 3, 3) and t.shape == (36, 3)
    # Every pose stands on the plane: z along its normal, the base centre on it.
    np.testing.assert_allclose(R[:, :, 2], np.tile(frame.R_base_plane[:, 2], (36, 1)), atol=1e-12)
    np.testing.assert_allclose((t - frame.origin_base) @ frame.R_base_plane[:, 2], 0.0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(plane[:3]) @ t[0] + plane[3], 0.0, atol=1e-9)
    np.testing.assert_allclose(np.einsum("kji,kjl->kil", R, R), np.tile(np.eye(3), (36, 1, 1)), atol=1e-12)
    # Successive yaws 10 degrees apart.
    turn = np.degrees(np.arccos(np.clip(np.einsum("ij,ij->i", R[1:, :, 0], R[:-1, :, 0]), -1, 1)))
    np.testing.assert_allclose(turn, 10.0, atol=1e-9)
    # At the yaw nearest the truth the start lies within a few centimetres of the true pose
    # (inside the registration's 3 cm reach).
    poses = [np.block([[R[k], t[k][:, None]], [np.zeros((1, 3)), np.ones((1, 1))]]) for k in range(36)]
    errors = [orientation_error_deg(T, T_true, (0.0,)) for T in poses]
    k = int(np.argmin(errors))
    assert errors[k] <= 5.0
    assert np.linalg.norm(t[k][:2] - T_true[:2, 3]) <= 0.03


def test_footprint_gates_skip_templates_too_narrow_or_too_tall(library, captures):
    """The tool's scan (27 cm long, 3.5 cm tall) registers no template narrower than it or
    taller than its top by 3 cm: the bowl (13 cm across, 6.3 cm tall) and every bottle."""
    _, points, camera, plane, _ = captures[5]
    result = TemplateMatcher(library).match(points, camera_position_base=camera, plane_base=plane)
    assert [c.template_name for c in result.candidates] == ["tool"]
    wide = TemplateMatcher(TemplateLibrary([library["bowl"], library["can"]]))
    unmatched = wide.match(points, camera_position_base=camera, plane_base=plane)
    assert (
        not unmatched.matched
        and "no template of its size" in unmatched.reason
        and "cm across" in unmatched.reason
    )


def test_footprint_measures():
    rng = np.random.default_rng(0)
    square = rng.uniform(-0.05, 0.05, (4000, 2))  # 10 cm square: diagonal 14.1 cm
    assert footprint_diameter_m(square) == pytest.approx(0.1 * math.sqrt(2), abs=0.003)
    c, s = math.cos(0.6), math.sin(0.6)
    strip = rng.uniform([-0.10, -0.01], [0.10, 0.01], (4000, 2)) @ np.array([[c, -s], [s, c]]).T
    # Along its principal axis, 2nd to 98th percentile of a uniform 20 cm: 19.2 cm.
    assert footprint_width_m(strip) == pytest.approx(0.192, abs=0.004)
    assert footprint_diameter_m(np.array([[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]])) == pytest.approx(0.2)


def test_yaw_symmetries_of_the_shipped_templates(library):
    assert yaw_symmetries_deg(library["box"]) == (0.0, 180.0)
    assert yaw_symmetries_deg(library["hex_block"]) == (0.0, 60.0, 120.0, 180.0, 240.0, 300.0)
    assert yaw_symmetries_deg(library["mug"]) == (0.0,)
    assert yaw_symmetries_deg(library["tool"]) == (0.0,)
    assert yaw_symmetries_deg(library["bowl"]) is None  # round at its 4 mm voxels


@pytest.mark.parametrize(
    "field, value",
    [
        ("coarse_yaw_steps", 3),
        ("coarse_starts", 0),
        ("coarse_candidates", 100),
        ("coarse_icp_schedule_m", (0.05, 0.01)),
        ("coarse_icp_schedule_m", ()),
        ("coarse_separation_deg", 200.0),
        ("width_margin_m", 0.0),
        ("coarse_max_iterations", 0),
    ],
)
def test_bad_coarse_search_settings_are_config_errors(field, value):
    with pytest.raises(ConfigError, match=field.split("_m")[0].split("_deg")[0][:12]):
        MatchingConfig(**{field: value}).validate()


def test_distinct_poses_count_converged_starts_once():
    from sharedgrasp.perception.matching import distinct_poses

    def pose(yaw_deg, x_m=0.0):
        c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
        T = np.eye(4)
        T[:2, :2] = [[c, -s], [s, c]]
        T[0, 3] = x_m
        return T

    poses = [pose(0.0), pose(2.0), pose(30.0), pose(1.0, 0.05), pose(90.0)]
    kept = distinct_poses(poses, 3, 0.01)
    # 2 degrees from the first is the same pose; 30 degrees or 5 cm away are not.
    assert [P is Q for P, Q in zip(kept, [poses[0], poses[2], poses[3]], strict=True)] == [True] * 3
    assert len(distinct_poses(poses, 10, 0.01)) == 4


def test_unpickled_clouds_go_into_the_kernels_like_fresh_ones(library, captures):
    """An unpickled array carries a float64 dtype equal to numpy's but not the same object; the
    kernels take it as any float64 cloud (they rejected it: "points must be float64, got
    float64")."""
    import pickle

    from sharedgrasp.perception import kernels

    _, points, _, _, T_true = captures[0]
    fresh = (np.ascontiguousarray(points, dtype=np.float64), np.linalg.inv(T_true))
    stored = pickle.loads(pickle.dumps(fresh))
    assert stored[0].dtype == np.float64 and stored[0].dtype is not np.dtype(np.float64)
    voxel = {"angles_deg": (), "voxel_size_m": 0.005}
    np.testing.assert_array_equal(
        kernels.voxel_merge_rotations(stored[0], np.zeros(3), np.array([0.0, 0.0, 1.0]), **voxel)[0],
        kernels.voxel_merge_rotations(fresh[0], np.zeros(3), np.array([0.0, 0.0, 1.0]), **voxel)[0],
    )
    target = kernels.IcpTarget(library["box"].points_object, library["box"].normals_object)
    a, b = (target.register(s, T, max_correspondence_m=0.01) for s, T in (stored, fresh))
    np.testing.assert_array_equal(a.T_target_source, b.T_target_source)
    assert a.fitness > 0.9
