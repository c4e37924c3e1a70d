"""Template matching (Algorithm 1) on synthetic partial clouds with known poses."""

import numpy as np
import pytest
from synthetic_scenes import (
    CAMERA_POSITION_BASE,
    PAPER_BOTTLES,
    bottle_profile,
    bottle_scene,
    box_surface,
    captured_template,
    place,
    pose,
    render,
    revolve,
    table_surface,
)

from sharedgrasp.errors import InputError
from sharedgrasp.perception.compensation import CompensationConfig, PointCloudCompensator
from sharedgrasp.perception.library import TemplateLibrary
from sharedgrasp.perception.matching import MatchingConfig, TemplateMatcher
from sharedgrasp.perception.segmentation import SegmentationConfig, Segmenter

TABLE_COLOUR = np.array([0.6, 0.5, 0.3])


def _scene(rng, objects):
    """Render [(surface in the object frame, T_base_object, colour)] on the table: (points, colours)."""
    surfaces = [(table_surface(rng), TABLE_COLOUR)] + [(place(s, T), np.asarray(c)) for s, T, c in objects]
    return render(surfaces, rng)


def _bottle(name, rng):
    d, h = PAPER_BOTTLES[name][:2]
    return revolve(bottle_profile(d, h), rng, 0.001)


def _captured(name, surface, colour, rng):
    """A template captured like the builder does: the object alone at (0.74, -0.07), one view."""
    return captured_template(name, *_scene(rng, [(surface, pose((0.74, -0.07)), colour)]))[0]


@pytest.fixture(scope="module")
def library():
    """The three paper bottles, each captured alone."""
    rng = np.random.default_rng(100)
    return TemplateLibrary(
        [_captured(name, _bottle(name, rng), PAPER_BOTTLES[name][3], rng) for name in PAPER_BOTTLES]
    )


@pytest.fixture(scope="module")
def matcher(library):
    return TemplateMatcher(library)


def _match_clusters(matcher, points, colours):
    seg = Segmenter().segment(points, colours)
    return seg, [
        (
            c,
            matcher.match(
                c.points_base, camera_position_base=CAMERA_POSITION_BASE, plane_base=seg.plane_base
            ),
        )
        for c in seg.clusters
    ]


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_identifies_and_recovers_pose(matcher, seed):
    """Measured over seeds 1-6: axis error <= 0.14 deg, base-centre error <= 0.72 mm (bounds: x3)."""
    rng = np.random.default_rng(seed)
    points, colours, poses = bottle_scene(rng, jitter_m=0.01)
    _, results = _match_clusters(matcher, points, colours)
    assert len(results) == 3
    for cluster, result in results:
        name = min(poses, key=lambda n: np.linalg.norm(poses[n][:2, 3] - cluster.centroid_base[:2]))
        T_true = poses[name]
        assert result.matched, result.reason
        assert result.template_name == name
        T = result.T_base_object
        axis_error = np.degrees(np.arccos(np.clip(T[:3, 2] @ T_true[:3, 2], -1, 1)))
        assert axis_error < 0.5
        assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 0.002
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-9)
        # The completed cloud is the template in place plus the observed points.
        template = matcher.library[name]
        assert len(result.completed_points_base) == template.point_count + len(result.observed_points_base)
        assert result.score > 0.8 and result.time_ms > 0
        assert len(result.candidates) == 3


def test_templates_shorter_than_the_scan_are_not_registered(library, rng):
    """A 10 cm tin added to the library: a bottle's scan (20-22 cm tall) never registers it and
    gets the same match as without it; a scan taller than every template is unmatched with its
    height in the reason; without a support plane every template is tried."""
    tin = _captured("tin", revolve(bottle_profile(0.065, 0.10), rng, 0.001), (0.5, 0.5, 0.5), rng)
    with_tin = TemplateMatcher(TemplateLibrary([*library.templates, tin]))
    points, colours, _ = bottle_scene(np.random.default_rng(5), ("bottle_blue",))
    seg = Segmenter().segment(points, colours)
    (cluster,) = seg.clusters
    kwargs = {"camera_position_base": CAMERA_POSITION_BASE, "plane_base": seg.plane_base}
    ours, reference = (
        with_tin.match(cluster.points_base, **kwargs),
        TemplateMatcher(library).match(cluster.points_base, **kwargs),
    )
    assert "tin" not in [c.template_name for c in ours.candidates]
    assert ours.template_name == reference.template_name == "bottle_blue"
    np.testing.assert_array_equal(ours.T_base_object, reference.T_base_object)
    tall = TemplateMatcher(TemplateLibrary([tin])).match(cluster.points_base, **kwargs)
    assert not tall.matched and "taller than every template" in tall.reason and "10." in tall.reason
    no_plane = with_tin.match(cluster.points_base, camera_position_base=CAMERA_POSITION_BASE)
    assert "tin" in [c.template_name for c in no_plane.candidates]


def test_without_support_plane_still_matches_pose(matcher, rng):
    """Without the table, templates that differ only in height are not told apart; the pose still is."""
    points, colours, poses = bottle_scene(rng, ("bottle_blue",))
    (cluster,) = Segmenter().segment(points, colours).clusters
    result = matcher.match(cluster.points_base, camera_position_base=CAMERA_POSITION_BASE)
    assert result.matched
    # The axis is found to within the radius difference of the templates (2.5 mm); the height
    # may be that of a taller template.
    assert np.linalg.norm(result.T_base_object[:2, 3] - poses["bottle_blue"][:2, 3]) < 0.005
    assert result.candidates and all(c.support_gap_m is None for c in result.candidates)


@pytest.mark.parametrize("size", [(0.065, 0.065, 0.21), (0.25, 0.30, 0.12)])
def test_box_is_unmatched(matcher, rng, size):
    points, colours = _scene(
        rng, [(box_surface(size, rng, 0.001), pose((0.72, -0.05), 0.4), (0.7, 0.7, 0.1))]
    )
    _, results = _match_clusters(matcher, points, colours)
    assert len(results) == 1
    cluster, result = results[0]
    assert not result.matched and result.template_name is None and result.T_base_object is None
    assert result.reason
    np.testing.assert_array_equal(
        result.completed_points_base, cluster.points_base
    )  # the raw cloud passes on


def test_unknown_bottle_is_unmatched(matcher, rng):
    wide = revolve(bottle_profile(0.09, 0.15), rng, 0.001)
    points, colours = _scene(rng, [(wide, pose((0.74, -0.05)), (0.9, 0.9, 0.9))])
    ((_, result),) = _match_clusters(matcher, points, colours)[1]
    assert not result.matched


def test_touching_objects(matcher, rng):
    r = PAPER_BOTTLES["bottle_red"][0] / 2
    objects = [
        (_bottle("bottle_red", rng), pose((0.72, 0.0)), (0.8, 0.1, 0.1)),
        (_bottle("bottle_red", rng), pose((0.72, -2 * r - 0.0005)), (0.8, 0.1, 0.1)),
    ]
    points, colours = _scene(rng, objects)
    # Told apart by shape, each is matched ...
    _, results = _match_clusters(matcher, points, colours)
    assert len(results) == 2 and all(r.matched and r.template_name == "bottle_red" for _, r in results)
    # ... and left merged, the pair fits no template.
    seg = Segmenter(SegmentationConfig(split_by_shape=False)).segment(points, colours)
    assert len(seg.clusters) == 1 and seg.clusters[0].merged
    merged = matcher.match(
        seg.clusters[0].points_base, camera_position_base=CAMERA_POSITION_BASE, plane_base=seg.plane_base
    )
    assert not merged.matched


def test_bad_clouds_give_unmatched_results(matcher, rng):
    camera = CAMERA_POSITION_BASE
    for cloud in (np.empty((0, 3)), np.zeros((20, 3)), np.full((500, 3), np.nan)):
        result = matcher.match(cloud, camera_position_base=camera)
        assert not result.matched and "fewer than" in result.reason
    flat = np.column_stack([rng.uniform(0.7, 0.8, (800, 2)), np.full(800, 0.52)])
    assert not matcher.match(flat, camera_position_base=camera).matched
    tiny = rng.normal([0.7, 0.0, 0.55], 0.002, (300, 3))
    result = matcher.match(tiny, camera_position_base=camera)
    assert not result.matched and "tiny" in result.reason
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        matcher.match(np.zeros((30, 2)), camera_position_base=camera)


def test_some_nan_points_are_ignored(matcher, rng):
    points, colours, _ = bottle_scene(rng, ("bottle_red",))
    seg = Segmenter().segment(points, colours)
    dirty = seg.clusters[0].points_base.copy()
    dirty[::7] = np.nan
    result = matcher.match(dirty, camera_position_base=CAMERA_POSITION_BASE, plane_base=seg.plane_base)
    assert result.matched and result.template_name == "bottle_red"
    assert np.all(np.isfinite(result.completed_points_base))


def test_matching_is_deterministic(matcher):
    points, colours, _ = bottle_scene(np.random.default_rng(5), ("bottle_green",))
    (cluster,) = Segmenter().segment(points, colours).clusters
    a = matcher.match(cluster.points_base, camera_position_base=CAMERA_POSITION_BASE)
    b = matcher.match(cluster.points_base, camera_position_base=CAMERA_POSITION_BASE)
    np.testing.assert_array_equal(a.T_base_object, b.T_base_object)


def test_feature_based_registration(library, rng):
    """FPFH + RANSAC coarse alignment (the alternative for non-symmetric objects), then the kernel ICP."""
    matcher = TemplateMatcher(library, MatchingConfig(method="feature", seed=1))
    points, colours, poses = bottle_scene(rng, ("bottle_green",))
    seg = Segmenter().segment(points, colours)
    (cluster,) = seg.clusters
    result = matcher.match(
        cluster.points_base, camera_position_base=CAMERA_POSITION_BASE, plane_base=seg.plane_base
    )
    assert result.matched and result.template_name == "bottle_green"
    T, T_true = result.T_base_object, poses["bottle_green"]
    assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 0.01
    assert np.degrees(np.arccos(np.clip(T[:3, 2] @ T_true[:3, 2], -1, 1))) < 5.0


def test_algorithm_1_over_a_scene(library, rng):
    compensator = PointCloudCompensator(library, CompensationConfig(self_filter=False))
    points, colours, _ = bottle_scene(rng, jitter_m=0.005)
    output = compensator.compensate(points, colours, camera_position_base=CAMERA_POSITION_BASE)
    assert len(output.objects) == 3 and all(o.matched for o in output.objects)
    names = sorted(o.result.template_name for o in output.objects)
    assert names == sorted(PAPER_BOTTLES)
    for cloud, obj in zip(output.completed_clouds, output.objects, strict=True):
        assert len(cloud) > 2 * len(obj.cluster)  # the unseen back is filled in
