"""Objects of any shape: mesh files (OBJ, STL, PLY) and generated shapes, object files and mesh
files in user scenes, their mass properties, the physics of a mesh object (it stands, is grasped,
lifted and placed), and 6-DoF matching of an asymmetric object from simulated captures."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import trimesh
from test_sim import carry_and_drop, grasp_from_the_front, move_arm

from sharedgrasp.errors import AssetError, ConfigError, SharedGraspError
from sharedgrasp.sim import Scene, World
from sharedgrasp.sim.meshes import GENERATORS, convex_decomposition, read_mesh_file
from sharedgrasp.sim.objects import (
    catalogue_names,
    load_object_file,
    load_object_spec,
    mesh_file_spec,
    object_model,
    resolve_object_spec,
)
from sharedgrasp.sim.scene import load_scene_spec

NEW_OBJECTS = ["box", "mug", "bowl", "tool", "can", "hex_block"]
SCENE_HEADER = 'name = "user"\n'


@pytest.fixture(scope="module")
def mesh_files(tmp_path_factory) -> dict[str, Path]:
    """A 4 x 6 x 10 cm box written as OBJ, STL and PLY, and an L-shaped (concave) prism as OBJ."""
    folder = tmp_path_factory.mktemp("meshes")
    box = trimesh.creation.box(extents=(0.04, 0.06, 0.10))
    files = {}
    for suffix in ("obj", "stl", "ply"):
        files[suffix] = folder / f"block.{suffix}"
        box.export(files[suffix])
    # An L-shaped prism, 5 cm tall: the outline fanned from its reflex corner (index 4), the sides
    # as quads; trimesh orients the faces outwards.
    outline = np.array(
        [[-0.04, -0.04], [0.04, -0.04], [0.04, 0.04], [0.01, 0.04], [0.01, -0.01], [-0.04, -0.01]]
    )
    n = len(outline)
    vertices = np.vstack(
        [np.column_stack([outline, np.zeros(n)]), np.column_stack([outline, np.full(n, 0.05)])]
    )
    cap = [(4, 5, 0), (4, 0, 1), (4, 1, 2), (4, 2, 3)]
    faces = [f[::-1] for f in cap] + [(a + n, b + n, c + n) for a, b, c in cap]
    faces += [t for i in range(n) for t in ((i, (i + 1) % n, (i + 1) % n + n), (i, (i + 1) % n + n, i + n))]
    ell = trimesh.Trimesh(vertices, np.array(faces))
    trimesh.repair.fix_normals(ell)
    assert ell.is_watertight
    files["ell"] = folder / "ell.obj"
    ell.export(files["ell"])
    files["broken"] = folder / "broken.obj"
    files["broken"].write_text("v 0 0 0\nthis is not an obj file\nf 1 2 3\n")
    files["mm"] = folder / "block_mm.stl"
    trimesh.creation.box(extents=(40.0, 60.0, 100.0)).export(files["mm"])
    return files


# -- loading: good and broken files ----------------------------------------------------------------
@pytest.mark.parametrize("suffix", ["obj", "stl", "ply"])
def test_each_mesh_format_gives_the_box_volume_mass_and_inertia(mesh_files, suffix):
    spec = mesh_file_spec(mesh_files[suffix], mass_kg=0.24, lateral_friction=0.5)
    model = object_model(spec)
    assert model.mesh.volume_m3 == pytest.approx(0.04 * 0.06 * 0.10, rel=1e-5)
    assert model.height_m == pytest.approx(0.10, abs=1e-6)  # STL and PLY hold 32-bit floats
    # The object frame: origin at the bottom centre, z up.
    np.testing.assert_allclose(model.centroid_object, [0.0, 0.0, 0.05], atol=1e-6)
    m, (a, b, c) = 0.24, (0.04, 0.06, 0.10)
    expected = m / 12 * np.array([b * b + c * c, a * a + c * c, a * a + b * b])
    np.testing.assert_allclose(np.diag(model.inertia_object), expected, rtol=1e-6)
    assert len(model.collision_pieces) == 1  # convex: its own hull


def test_millimetre_files_need_a_scale(mesh_files):
    with pytest.raises(ConfigError, match=r"block_mm\.stl.*scale"):
        read_mesh_file(mesh_files["mm"])
    mesh, closed = read_mesh_file(mesh_files["mm"], scale=0.001)
    assert closed and mesh.volume_m3 == pytest.approx(0.04 * 0.06 * 0.10, rel=1e-6)


def test_broken_and_missing_mesh_files_name_the_file(mesh_files, tmp_path):
    with pytest.raises(AssetError, match=r"broken\.obj"):
        read_mesh_file(mesh_files["broken"])
    with pytest.raises(AssetError, match=r"nothing\.stl does not exist"):
        read_mesh_file(tmp_path / "nothing.stl")
    with pytest.raises(ConfigError, match=r"thing\.dae.*\.obj"):
        read_mesh_file(tmp_path / "thing.dae")
    with pytest.raises(ConfigError, match="needs mass_kg and lateral_friction"):
        resolve_object_spec(str(mesh_files["obj"]))


def test_a_concave_mesh_is_decomposed_into_convex_pieces_of_its_volume(mesh_files):
    mesh, closed = read_mesh_file(mesh_files["ell"])
    assert closed
    pieces = convex_decomposition(mesh, name="ell")
    assert len(pieces) >= 2
    total = sum(piece.volume_m3 for piece in pieces)
    # An L of a 8 x 3 cm strip and a 3 x 5 cm column, 5 cm tall; CoACD's pieces hug it within 10 %
    # (its hull is 30 % larger).
    assert total == pytest.approx(0.05 * (0.08 * 0.03 + 0.03 * 0.05), rel=0.10)
    again = convex_decomposition(mesh, name="ell")  # the cached result is the same
    assert [len(p.vertices) for p in again] == [len(p.vertices) for p in pieces]


def test_object_toml_with_a_mesh_file_relative_to_it(mesh_files, tmp_path):
    (tmp_path / "block.toml").write_text(
        f'name = "block"\nrgba = [0.2, 0.6, 0.2, 1.0]\nmass_kg = 0.2\nlateral_friction = 0.7\n'
        f'[mesh]\nfile = "{Path("..") / mesh_files["obj"].parent.name / "block.obj"}"\n'
    )
    # The path is relative to the object file: the meshes folder is a sibling of tmp_path.
    spec = load_object_file(tmp_path / "block.toml")
    assert Path(spec.mesh.file).is_absolute()
    assert object_model(spec).height_m == pytest.approx(0.10)


@pytest.mark.parametrize(
    ("body", "match"),
    [
        ('rgba = [1, 1, 1, 1]\nmass_kg = 0.2\nlateral_friction = 0.5\n', "exactly one of \\[profile\\]"),
        ('rgba = [1, 1, 1, 1]\nmass_kg = 0.2\nlateral_friction = 0.5\n[mesh]\ngenerator = "teapot"\n',
         "mesh.generator: unknown generator 'teapot'"),
        ('rgba = [1, 1, 1, 1]\nmass_kg = 0.2\nlateral_friction = 0.5\n[mesh]\nfile = "a.dae"\n', "mesh.file"),
        ('rgba = [1, 1, 1, 1]\nmass_kg = 99.0\nlateral_friction = 0.5\n[mesh]\ngenerator = "box"\n', "mass_kg"),
    ],
)  # fmt: skip
def test_broken_object_files_name_the_file_and_the_field(tmp_path, body, match):
    path = tmp_path / "bad.toml"
    path.write_text('name = "bad"\n' + body)
    with pytest.raises(ConfigError, match=match) as info:
        load_object_file(path)
    assert "bad.toml" in str(info.value)


# -- the shipped examples ------------------------------------------------------------------------
def test_the_catalogue_has_six_generated_objects_besides_the_bottles():
    assert set(NEW_OBJECTS) <= set(catalogue_names())
    assert set(NEW_OBJECTS) <= set(GENERATORS)
    for name in NEW_OBJECTS:
        assert load_object_spec(name).mesh.generator == name


@pytest.mark.parametrize("name", NEW_OBJECTS)
def test_generated_pieces_are_convex_and_their_union_has_the_shape_s_volume(name):
    model = object_model(load_object_spec(name))
    for piece in model.collision_pieces:
        hull = trimesh.Trimesh(piece.vertices, piece.triangles).convex_hull
        assert piece.volume_m3 == pytest.approx(hull.volume, rel=1e-6)
    total = sum(piece.volume_m3 for piece in model.collision_pieces)
    params = {"box": 0.06 * 0.09 * 0.15, "can": math.pi * 0.033**2 * 0.12,
              "hex_block": 1.5 * math.sqrt(3) * 0.035**2 * 0.11,
              "tool": 0.24 * 0.028**2 + 0.09 * 0.032**2}  # fmt: skip
    if name in params:
        assert total == pytest.approx(params[name], rel=0.01)
    if name == "mug":  # 12 polygonal wall sectors, a bottom disc and a three-bar handle
        wall = math.pi * (0.04**2 - 0.034**2) * 0.092
        assert total == pytest.approx(wall + math.pi * 0.04**2 * 0.008 + 0.0121 * 0.0144 * 0.17, rel=0.06)


# -- scenes with object files and mesh files ---------------------------------------------------------
def test_scene_with_a_catalogue_name_an_object_file_and_a_mesh_file(mesh_files, tmp_path):
    obj_toml = tmp_path / "cube.toml"
    obj_toml.write_text('name = "cube"\nrgba = [0.9, 0.1, 0.1, 1.0]\nmass_kg = 0.1\nlateral_friction = 0.6\n'
                        '[mesh]\ngenerator = "box"\nparameters = { size_m = [0.05, 0.05, 0.05] }\n')  # fmt: skip
    scene_file = tmp_path / "user.toml"
    scene_file.write_text(
        SCENE_HEADER + 'task_order = [3, 1, 2]\n'
        '[[objects]]\nname = "bottle_blue"\nposition_m = [0.70, 0.10]\n'
        '[[objects]]\nfile = "cube.toml"\nposition_m = [0.74, -0.05]\n'
        f'[[objects]]\nfile = "{mesh_files["stl"]}"\nmass_kg = 0.2\nlateral_friction = 0.6\n'
        'rgba = [0.1, 0.8, 0.1, 1.0]\nposition_m = [0.78, -0.20]\n'
    )  # fmt: skip
    spec = load_scene_spec(scene_file)
    assert [o.key for o in spec.objects] == ["bottle_blue", "cube", "block"]
    assert spec.task == ((3, 1, 2), 1)
    with World() as world:
        scene = Scene.build(world, scene_file)
        scene.settle(1.0)
        for key, obj in scene.objects.items():  # everything stands where it was put
            np.testing.assert_allclose(
                scene.object_pose(key)[:3, 3], obj.T_base_object_initial[:3, 3], atol=2e-3
            )
            assert scene.object_axis(key)[2] > math.cos(math.radians(1.0))


@pytest.mark.parametrize(
    ("objects", "match"),
    [
        ('[[objects]]\nfile = "x.stl"\nposition_m = [0.7, 0.0]\nlateral_friction = 0.5\n', r"objects\[0\]\.mass_kg"),
        ('[[objects]]\nname = "bottle_blue"\nfile = "x.stl"\nposition_m = [0.7, 0.0]\n', "exactly one of name"),
        ('[[objects]]\nname = "bottle_blue"\nmass_kg = 0.3\nposition_m = [0.7, 0.0]\n', r"objects\[0\]\.mass_kg"),
        ('[[objects]]\nfile = "missing.toml"\nposition_m = [0.7, 0.0]\n', "missing.toml does not exist"),
        ('[[objects]]\nfile = "missing.ply"\nmass_kg = 0.3\nlateral_friction = 0.5\nposition_m = [0.7, 0.0]\n',
         "missing.ply does not exist"),
        ('task_order = [1, 4]\n[[objects]]\nname = "bottle_blue"\nposition_m = [0.7, 0.0]\n', r"task_order: \[4\]"),
        ('[[objects]]\nname = "tool"\nposition_m = [0.75, 0.55]\n', r"objects\[0\]\.position_m.*off the table"),
    ],
)  # fmt: skip
def test_broken_scene_files_name_the_file_and_the_field(tmp_path, objects, match):
    path = tmp_path / "broken_scene.toml"
    path.write_text(SCENE_HEADER + objects)
    with pytest.raises(SharedGraspError, match=match) as info:
        load_scene_spec(path)
    assert "broken_scene.toml" in str(info.value)


# -- physics: a mesh object is grasped, lifted and placed --------------------------------------------
@pytest.fixture(scope="module")
def box_pick(arm):
    """The generated box (6 cm across the closing axis) stands, is grasped from the front, lifted
    10 cm and dropped into the placing box."""
    spec = dataclasses.replace(load_scene_spec("single"), objects=())
    with World() as world:
        scene = Scene.build(world, spec)
        scene.add_object("box", scene.table_pose((0.74, -0.07), math.pi / 2), "box")
        scene.settle(1.0)
        stood = scene.object_axis("box")[2]
        g = scene.robot.gripper
        c = scene.object_centroid("box")
        z = scene.table.top_height_m + 0.08
        q_lift = grasp_from_the_front(scene, arm, c, z)
        opening = g.opening_m()
        body = scene.objects["box"].body_id
        z0 = scene.object_centroid("box")[2]
        move_arm(scene, q_lift, 1.5)
        world.step_for(0.5)
        rise = scene.object_centroid("box")[2] - z0
        holding = g.is_holding(body)
        carry_and_drop(scene, arm, g, c[:2], z + 0.22, q_lift)
        return {
            "stood": stood,
            "opening": opening,
            "rise": rise,
            "holding": holding,
            "in_box": scene.in_box("box"),
        }


def test_a_mesh_object_stands_is_grasped_lifted_and_placed(box_pick):
    assert box_pick["stood"] > math.cos(math.radians(1.0))
    assert box_pick["opening"] == pytest.approx(0.06, abs=2e-3)  # the fingers stop at the box's width
    assert box_pick["holding"]
    assert box_pick["rise"] == pytest.approx(0.10, abs=0.01)
    assert box_pick["in_box"]


# -- 6-DoF matching of an asymmetric object from simulated captures -----------------------------------
@pytest.fixture(scope="module")
def mug_captures():
    """The mug's all-round template, and captures of the mug at known poses on the table."""
    from sharedgrasp.experiments.template_builder import (
        SimCapture,
        TemplateBuildConfig,
        capture_alone,
        capture_segmenter,
        capture_template,
    )

    config = TemplateBuildConfig()
    segmenter = capture_segmenter(config)
    captures = []
    with SimCapture(config.scene, seed=0) as capture:
        template = capture_template(capture, "mug", config, segmenter)
        for xy, yaw in (
            ((0.74, -0.07), 1.4),
            ((0.78, -0.15), 2.5),
            ((0.72, 0.0), -2.0),
            ((0.70, -0.12), -0.7),
        ):
            frame, seg, cluster, T_true = capture_alone(capture, "mug", xy, yaw, segmenter)
            captures.append((cluster.points_base, frame.T_base_camera[:3, 3], seg.plane_base, T_true))
    return template, captures


def test_all_round_template_is_asymmetric_and_holds_the_handle(mug_captures):
    template, _ = mug_captures
    assert not template.symmetric
    assert len(template.capture_poses) == 4
    # The handle reaches 3.5 cm beyond the 4 cm body radius, on +x of the object frame (the mug's
    # frame origin is its bounding box's bottom centre, 1.75 cm from the cup's axis towards it).
    x = template.points_object[:, 0]
    assert x.max() == pytest.approx(0.0575, abs=0.006)
    assert x.min() == pytest.approx(-0.0575, abs=0.006)


def test_six_dof_matching_recovers_the_mug_s_known_poses(mug_captures):
    from sharedgrasp.perception.library import TemplateLibrary
    from sharedgrasp.perception.matching import TemplateMatcher

    template, captures = mug_captures
    matcher = TemplateMatcher(TemplateLibrary([template]))
    errors = []
    for points, camera, plane, T_true in captures:
        result = matcher.match(points, camera_position_base=camera, plane_base=plane)
        assert result.matched, result.reason
        R = result.T_base_object[:3, :3].T @ T_true[:3, :3]
        angle = math.degrees(math.acos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0)))
        errors.append((angle, float(np.linalg.norm(result.T_base_object[:3, 3] - T_true[:3, 3]))))
    angles, offsets = np.array(errors).T
    assert np.median(angles) <= 5.0, errors
    assert np.median(offsets) <= 0.005, errors


# -- identification: two bottles 5 mm apart in diameter ------------------------------------------------
def _bottle_file(folder: Path, name: str, diameter_m: float) -> Path:
    path = folder / f"{name}.toml"
    path.write_text(
        f'name = "{name}"\nrgba = [0.2, 0.3, 0.8, 1.0]\nmass_kg = 0.4\nlateral_friction = 0.5\n'
        f"[profile]\nbody_diameter_m = {diameter_m}\nbody_height_m = 0.135\nshoulder_height_m = 0.042\n"
        "neck_diameter_m = 0.025\nneck_height_m = 0.010\ncap_diameter_m = 0.029\ncap_height_m = 0.018\n"
    )
    return path


def test_identification_separates_two_bottles_5_mm_apart_in_diameter(tmp_path):
    from sharedgrasp.experiments.template_builder import (
        SimCapture,
        TemplateBuildConfig,
        capture_segmenter,
        capture_template,
        nearest_cluster,
        robot_joint_positions,
    )
    from sharedgrasp.perception.library import TemplateLibrary
    from sharedgrasp.perception.matching import TemplateMatcher

    files = {"thin": _bottle_file(tmp_path, "thin", 0.060), "wide": _bottle_file(tmp_path, "wide", 0.065)}
    config = TemplateBuildConfig()
    segmenter = capture_segmenter(config)
    outcomes = []
    with SimCapture(config.scene, seed=0) as capture:
        library = TemplateLibrary(
            [capture_template(capture, str(f), config, segmenter) for f in files.values()]
        )
        matcher = TemplateMatcher(library)
        scene = capture.scene
        for name, file in files.items():
            for xy in ((0.70, 0.07), (0.74, -0.07), (0.76, -0.23), (0.80, 0.02)):
                scene.add_object(str(file), scene.table_pose(xy), "probe")
                frame = capture.xtion.capture()
                seg = segmenter.segment(
                    frame.points_base, frame.colors, joint_positions=robot_joint_positions(scene.robot)
                )
                cluster = nearest_cluster(seg.clusters, np.asarray(xy))
                result = matcher.match(
                    cluster.points_base,
                    camera_position_base=frame.T_base_camera[:3, 3],
                    plane_base=seg.plane_base,
                )
                outcomes.append((name, result.template_name, result.ambiguous))
                scene.remove_object("probe")
    wrong = [(i, truth, found, ambiguous) for i, (truth, found, ambiguous) in enumerate(outcomes)
             if truth != found or ambiguous]  # fmt: skip
    assert not wrong, wrong


# -- other commands ---------------------------------------------------------------------------------
def test_heatmap_source_of_a_mesh_object_sees_its_near_faces_and_completes_the_whole_surface():
    from sharedgrasp.experiments.heatmap import SyntheticMesh, synthetic_source

    source = synthetic_source("box")  # 6 x 9 x 15 cm
    assert isinstance(source, SyntheticMesh)
    p_obj = np.array([0.74, -0.07, 0.50])
    camera = np.array([0.24, -0.07, 1.26])  # in front of the box (-x side) and above
    completed = source.completed(p_obj, camera) - p_obj
    np.testing.assert_allclose(completed.min(axis=0), [-0.03, -0.045, 0.0], atol=0.004)
    np.testing.assert_allclose(completed.max(axis=0), [0.03, 0.045, 0.15], atol=0.004)
    raw = source.raw(p_obj, camera, seed=0) - p_obj
    # Only the front face (x = -3 cm) and the top (z = 15 cm) face the camera.
    on_front, on_top = np.abs(raw[:, 0] + 0.03) < 0.004, np.abs(raw[:, 2] - 0.15) < 0.004
    assert np.mean(on_front | on_top) > 0.99
    assert on_front.sum() > 100 and on_top.sum() > 100


def test_study_plans_every_trial_on_a_user_scene(tmp_path):
    from sharedgrasp.experiments.population import draw_population
    from sharedgrasp.experiments.study import StudyConfig, plan_trials

    scene = Path(__file__).resolve().parents[1] / "assets" / "scenes" / "mixed.toml"
    config = StudyConfig(subjects=1, experiments=(2,), repetitions=1, scene=str(scene))
    config.validate()
    trials = plan_trials(config, draw_population(1, seed=0))
    assert trials and all(t.config.scene == str(scene) for t in trials)
    with pytest.raises(SharedGraspError, match=r"nowhere\.toml"):
        StudyConfig(scene=str(tmp_path / "nowhere.toml")).validate()
