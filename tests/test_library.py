"""Template library: round trip, validation of every corrupt case, atomic writes, template building."""

import json

import numpy as np
import pytest
from synthetic_scenes import PAPER_BOTTLES, TABLE_Z_M, bottle_scene, captured_template

from sharedgrasp.errors import AssetError, ConfigError, InputError
from sharedgrasp.perception.library import (
    MANIFEST_NAME,
    CapturePose,
    Template,
    TemplateLibrary,
    object_frame,
)


def _template(name: str, rng, n: int = 200) -> Template:
    theta = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(0, 0.2, n)
    points = np.column_stack([0.03 * np.cos(theta), 0.03 * np.sin(theta), z])
    normals = np.column_stack([np.cos(theta), np.sin(theta), np.zeros(n)])
    T = np.eye(4)
    T[:3, 3] = [0.74, -0.07, 0.5]
    return Template(name, points, normals, 0.003, 0.06, 0.2, True, (CapturePose(T, np.eye(4)),))


@pytest.fixture
def library_dir(tmp_path, rng):
    return TemplateLibrary([_template("a", rng), _template("b", rng)]).write(tmp_path / "lib")


def test_round_trip(library_dir, rng):
    loaded = TemplateLibrary.load(library_dir)
    assert loaded.names == ("a", "b")
    original = TemplateLibrary(
        [_template("a", np.random.default_rng(12345)), _template("b", np.random.default_rng(0))]
    )
    a = loaded["a"]
    np.testing.assert_array_equal(a.points_object, original["a"].points_object)
    np.testing.assert_array_equal(a.normals_object, original["a"].normals_object)
    assert (a.voxel_size_m, a.diameter_m, a.height_m, a.symmetric) == (0.003, 0.06, 0.2, True)
    np.testing.assert_array_equal(
        a.capture_poses[0].T_base_object, original["a"].capture_poses[0].T_base_object
    )
    manifest = json.loads((library_dir / MANIFEST_NAME).read_text())
    assert manifest["schema_version"] == 1
    entry = manifest["templates"][0]
    assert entry["point_count"] == 200 and entry["file"] == "a.npy" and len(entry["sha256"]) == 64
    with pytest.raises(KeyError, match="the library has"):
        loaded["c"]


def test_write_replaces_atomically(library_dir, rng):
    TemplateLibrary([_template("c", rng)]).write(library_dir)
    assert TemplateLibrary.load(library_dir).names == ("c",)
    assert not (library_dir / "a.npy").exists()
    assert sorted(p.name for p in library_dir.parent.iterdir()) == ["lib"]  # no temporary left


def _edit_manifest(directory, edit):
    path = directory / MANIFEST_NAME
    manifest = json.loads(path.read_text())
    edit(manifest)
    path.write_text(json.dumps(manifest))


def test_missing_point_file(library_dir):
    (library_dir / "b.npy").unlink()
    with pytest.raises(AssetError, match=r"b\.npy.*missing"):
        TemplateLibrary.load(library_dir)


def test_missing_manifest(tmp_path):
    with pytest.raises(AssetError, match="manifest not found"):
        TemplateLibrary.load(tmp_path)


def test_wrong_schema_version(library_dir):
    _edit_manifest(library_dir, lambda m: m.update(schema_version=2))
    with pytest.raises(AssetError, match=r"manifest\.json.*schema_version 2"):
        TemplateLibrary.load(library_dir)


def test_checksum_mismatch(library_dir):
    data = np.load(library_dir / "a.npy")
    data[0, 0] += 1e-3
    np.save(library_dir / "a.npy", data)
    with pytest.raises(AssetError, match=r"a\.npy: checksum mismatch"):
        TemplateLibrary.load(library_dir)


def _replace_points(directory, name, data):
    """Write a malformed point file and update its checksum, so only the content check can catch it."""
    import hashlib

    np.save(directory / f"{name}.npy", data, allow_pickle=True)
    digest = hashlib.sha256((directory / f"{name}.npy").read_bytes()).hexdigest()

    def edit(m):
        for entry in m["templates"]:
            if entry["name"] == name:
                entry["sha256"] = digest

    _edit_manifest(directory, edit)


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (np.zeros((200, 3)), r"expected float64 \(200, 6\)"),
        (np.zeros((200, 6), dtype=np.float32), "expected float64"),
        (np.full((200, 6), np.nan), "NaN"),
        (np.array([{"x": 1}], dtype=object), "not a readable .npy"),
        (np.zeros((200, 6)), "normals must be unit vectors"),
    ],
)
def test_malformed_points(library_dir, data, message):
    _replace_points(library_dir, "a", data)
    with pytest.raises(AssetError, match=rf"a\.npy.*{message}|{message}"):
        TemplateLibrary.load(library_dir)


def test_malformed_manifest_fields(library_dir):
    _edit_manifest(library_dir, lambda m: m["templates"][0].pop("voxel_size_m"))
    with pytest.raises(AssetError, match="missing key 'voxel_size_m'"):
        TemplateLibrary.load(library_dir)
    (library_dir / MANIFEST_NAME).write_text("{not json")
    with pytest.raises(AssetError, match="not valid JSON"):
        TemplateLibrary.load(library_dir)


def test_file_outside_library_is_rejected(library_dir):
    _edit_manifest(library_dir, lambda m: m["templates"][0].update(file="../a.npy"))
    with pytest.raises(AssetError, match=r"plain \.npy file name"):
        TemplateLibrary.load(library_dir)


def test_template_validation(rng):
    good = _template("a", rng)
    with pytest.raises(InputError, match="name"):
        Template("a/b", good.points_object, good.normals_object, 0.003, 0.06, 0.2)
    with pytest.raises(InputError, match="unique"):
        TemplateLibrary([good, good])


def test_object_frame():
    plane = np.array([0.0, 0.0, 1.0, -0.5])
    T = object_frame(np.array([0.7, 0.1, 0.72]), np.array([0.0, 0.0, 1.0]), plane, np.array([0.2, 0.1, 1.3]))
    np.testing.assert_allclose(T[:3, 3], [0.7, 0.1, 0.5], atol=1e-12)
    np.testing.assert_allclose(T[:3, 0], [1, 0, 0], atol=1e-12)  # away from the camera
    np.testing.assert_allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)


def test_template_from_capture_completes_the_shape(rng):
    """The merged template of a partial bottle covers every side, at the bottle's size, in its own frame."""
    points, colours, poses = bottle_scene(rng, ("bottle_green",))
    template, cluster = captured_template("bottle_green", points, colours)
    d, h = PAPER_BOTTLES["bottle_green"][:2]
    assert abs(template.diameter_m - d) < 0.003
    assert abs(template.height_m - h) < 0.005
    body = template.points_object[
        (template.points_object[:, 2] > 0.02) & (template.points_object[:, 2] < 0.1)
    ]
    angles = np.degrees(np.arctan2(body[:, 1], body[:, 0]))
    occupied = np.unique(np.floor((angles + 180) / 10))
    assert len(occupied) == 36  # all around, where the capture saw about half
    seen_body = cluster.points_base[
        (cluster.points_base[:, 2] > TABLE_Z_M + 0.02) & (cluster.points_base[:, 2] < TABLE_Z_M + 0.1)
    ]
    offset = seen_body[:, :2] - poses["bottle_green"][:2, 3]
    seen = np.degrees(np.arctan2(offset[:, 1], offset[:, 0]))
    assert len(np.unique(np.floor((seen + 180) / 10))) < 24
    # Normals point outward on the body.
    radial = body[:, :2] / np.linalg.norm(body[:, :2], axis=1, keepdims=True)
    body_normals = template.normals_object[
        (template.points_object[:, 2] > 0.02) & (template.points_object[:, 2] < 0.1)
    ]
    assert np.median(np.einsum("ij,ij->i", radial, body_normals[:, :2])) > 0.9
    assert template.points_object[:, 2].min() > -0.004


def test_default_library_matches_the_catalogue():
    from sharedgrasp.sim.objects import catalogue_names, load_object_spec, object_model

    library = TemplateLibrary.default()
    assert sorted(library.names) == catalogue_names()
    for template in library:
        spec = load_object_spec(template.name)
        if spec.profile is not None:  # a bottle
            assert template.symmetric
            assert abs(template.diameter_m - spec.profile.body_diameter_m) < 0.003
        else:  # a mesh object: all-round captures unless it is a body of revolution
            assert template.symmetric == spec.mesh.symmetric
        assert abs(template.height_m - object_model(spec).profile.height_m) < 0.005
        assert 2000 <= template.point_count <= 10000


def test_builder_captures_a_catalogue_object_reproducibly(tmp_path):
    """The simulator builder: a template of the catalogue bottle, the same twice for one seed."""
    from sharedgrasp.experiments.template_builder import build_and_write, build_library
    from sharedgrasp.sim.objects import load_object_spec

    first = build_library(["bottle_blue"], seed=3)
    written = TemplateLibrary.load(build_and_write(tmp_path / "lib", ["bottle_blue"], seed=3))
    np.testing.assert_array_equal(first["bottle_blue"].points_object, written["bottle_blue"].points_object)
    template = written["bottle_blue"]
    profile = load_object_spec("bottle_blue").profile
    assert abs(template.diameter_m - profile.body_diameter_m) < 0.003
    assert abs(template.height_m - profile.height_m) < 0.005
    # The capture pose in the manifest is where the builder put the object.
    np.testing.assert_allclose(template.capture_poses[0].T_base_object[:3, 3], [0.74, -0.07, 0.50], atol=1e-6)
    manifest = json.loads((tmp_path / "lib" / MANIFEST_NAME).read_text())
    assert manifest["provenance"]["seed"] == 3
    with pytest.raises(ConfigError, match="unknown objects"):
        build_library(["no_such_bottle"])
