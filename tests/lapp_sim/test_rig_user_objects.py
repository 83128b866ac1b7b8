"""A rig's own objects (``lapp_sim.user_objects``): mesh entries of a rig file's ``objects``, read with
trimesh, their collision parts covering the mesh, their words in the vocabulary of the rig's scenes,
rendered in twin scenes, and every bad mesh or name refused in one line naming the file and field."""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import trimesh
import yaml
from PIL import Image

from lapp_data.dataset import LappDataset
from lapp_data.episode import read_episode
from lapp_data.language import parse_prompt
from lapp_data.specs import to_dict
from lapp_sim.catalog import CATALOG, clear_user_categories, get_category, vocabulary
from lapp_sim.episodes import EpisodeConfig
from lapp_sim.rig import RigError, load_rig
from pipelines import build_shards, sim_render, validate
from tests.support.paths import DEFAULT_RIG

BOX_MM = (80.0, 60.0, 100.0)
"""A box in millimetres, the usual way a CAD export comes."""


@pytest.fixture(autouse=True)
def _forget_rig_objects():
    """Reading a rig registers its objects for the process; later tests must see the catalog alone."""
    yield
    clear_user_categories()


def _rig(tmp_path: Path, *entries, name: str = "rig.yaml") -> Path:
    data = yaml.safe_load(DEFAULT_RIG.read_text())
    data["objects"] = ["mustard", "spam", *entries]
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data))
    return path


def _box(tmp_path: Path, file: str = "meshes/box.obj", extents=BOX_MM) -> str:
    path = tmp_path / file
    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.creation.box(extents=extents).export(path)
    return file


def _widget(mesh: str, **fields) -> dict:
    return {"name": "widget box", "mesh": mesh, "scale": 0.001, "colour": "blue", "synonyms": ["widget"], **fields}


def _refusal(path: Path) -> str:
    with pytest.raises(RigError) as caught:
        load_rig(path)
    message = str(caught.value)
    assert "\n" not in message and message.startswith(f"{path}: "), message
    return message


@pytest.mark.parametrize("suffix", ["obj", "stl", "ply", "glb"])
def test_a_mesh_entry_becomes_an_object_of_the_mesh_size_resting_on_the_table(tmp_path, suffix):
    mesh = _box(tmp_path, f"meshes/box.{suffix}")
    rig = load_rig(_rig(tmp_path, _widget(mesh)))
    assert rig.object_names == ("mustard", "spam", "widget box")
    category = rig.categories()[2]
    assert category.split == "real_twin" and category.palette == ("blue",) and category.synonyms == ("widget",)
    geometry = get_category("widget box").build(0)
    lo, hi = geometry.bounds()
    np.testing.assert_allclose(hi - lo, np.asarray(BOX_MM) / 1000, atol=1e-6)
    np.testing.assert_allclose([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]], 0.0, atol=1e-9)
    assert len(geometry.parts) == 1  # convex: one hull is exact
    assert Path(category.visual_mesh).is_file()


def test_a_y_up_mesh_stands_upright(tmp_path):
    mesh = _box(tmp_path, "meshes/tall.glb", extents=(40.0, 150.0, 60.0))  # tall along y, as glTF has it
    load_rig(_rig(tmp_path, _widget(mesh, up="y")))
    lo, hi = get_category("widget box").build(0).bounds()
    np.testing.assert_allclose(hi - lo, [0.04, 0.06, 0.15], atol=1e-6)


def test_a_closed_non_convex_mesh_is_decomposed_into_parts_that_cover_it_and_cached(tmp_path, monkeypatch):
    ring = trimesh.creation.torus(major_radius=0.05, minor_radius=0.015, major_sections=24, minor_sections=12)
    (tmp_path / "ring.stl").write_bytes(ring.export(file_type="stl"))
    entry = {"name": "ring toy", "mesh": "ring.stl", "colour": [0.9, 0.4, 0.1]}
    rig = load_rig(_rig(tmp_path, entry))
    category = rig.categories()[2]
    assert category.palette == ("red",) and category.rgb == (0.9, 0.4, 0.1)  # said as the nearest name
    parts = get_category("ring toy").build(0).parts
    assert len(parts) > 1
    # every point of the solid (its surface, sampled) lies in some part: no collision can be missed
    canonical = ring.copy()
    canonical.apply_translation(-np.array([*(canonical.bounds.mean(axis=0)[:2]), canonical.bounds[0, 2]]))
    from scipy.spatial import ConvexHull  # heavy: scipy.spatial, for this test's containment check only

    points, _ = trimesh.sample.sample_surface(canonical, 400, seed=0)
    inside = np.zeros(len(points), dtype=bool)
    for part in parts:
        planes = ConvexHull(part.to_trimesh().vertices).equations  # n . x + d <= 0 inside, in the object frame
        inside |= (points @ planes[:, :3].T + planes[:, 3]).max(axis=1) <= 1e-7
    assert inside.all()
    # a second read takes the parts from the cache: the decomposition is not run again
    from lapp_sim import user_objects  # the module itself, to replace its decomposition

    def _not_again(*_args, **_kwargs):
        raise AssertionError("decomposed again: the cache was not read")

    monkeypatch.setattr(user_objects.decompose, "convex_decomposition", _not_again)
    clear_user_categories()
    load_rig(_rig(tmp_path, entry))
    assert len(get_category("ring toy").build(0).parts) == len(parts)


def test_an_open_mesh_collides_as_its_hull(tmp_path):
    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    box.update_faces(np.arange(len(box.faces)) != 0)  # one triangle gone: no inside
    box.export(tmp_path / "open.ply")
    load_rig(_rig(tmp_path, {"name": "open crate", "mesh": "open.ply"}))
    lo, hi = get_category("open crate").build(0).bounds()
    np.testing.assert_allclose(hi - lo, 0.1, atol=1e-6)


def test_the_user_words_join_the_vocabulary_only_while_the_rig_is_read(tmp_path):
    before = set(vocabulary().terms)
    assert before == set(CATALOG)
    load_rig(_rig(tmp_path, _widget(_box(tmp_path))))
    vocab = vocabulary()
    assert set(vocab.terms) == before | {"widget box"}
    items = parse_prompt("you may push the widget and the mustard bottle", vocab)
    assert [i.category for i in items] == ["widget box", "mustard"]
    assert [i.category for i in parse_prompt("blue widget box", vocab)] == ["widget box"]
    clear_user_categories()
    assert set(vocabulary().terms) == before


def test_the_rig_record_holds_the_mesh_checksum_so_a_changed_mesh_changes_the_config(tmp_path):
    path = _rig(tmp_path, _widget(_box(tmp_path)))
    first = EpisodeConfig(split="twin", rig=load_rig(path)).record()
    entry = first["rig"]["objects"][2]
    assert entry["name"] == "widget box" and len(entry["mesh_sha256"]) == 64
    _box(tmp_path, extents=(80.0, 60.0, 120.0))
    second = EpisodeConfig(split="twin", rig=load_rig(path)).record()
    assert second["rig"]["objects"][2]["mesh_sha256"] != entry["mesh_sha256"]
    assert to_dict(load_rig(DEFAULT_RIG))["objects"] == yaml.safe_load(DEFAULT_RIG.read_text())["objects"]


def _write(tmp_path: Path, name: str, content: bytes) -> str:
    (tmp_path / name).write_bytes(content)
    return name


BAD_MESHES = {
    "missing": (lambda t: "meshes/nope.obj", "objects[2].mesh: {dir}/meshes/nope.obj: no such file"),
    "empty": (lambda t: _write(t, "empty.stl", b""), "objects[2].mesh: {dir}/empty.stl: the file is empty"),
    "not a mesh": (lambda t: _write(t, "notes.obj", b"hello, this is not a mesh\n"),
                   "objects[2].mesh: {dir}/notes.obj: holds no triangles"),
    "garbage glb": (lambda t: _write(t, "bad.glb", b"\x00\x01garbage" * 10), "objects[2].mesh: {dir}/bad.glb: not a"),
    "other format": (lambda t: _write(t, "box.step", b"ISO-10303-21;"), "objects[2].mesh: {dir}/box.step: not a mesh file"),
    "a folder": (lambda t: (t / "dir.obj").mkdir() or "dir.obj", "objects[2].mesh: {dir}/dir.obj: is a folder"),
}


@pytest.mark.parametrize("case", BAD_MESHES)
def test_a_bad_mesh_file_is_one_line_naming_the_rig_file_and_the_field(tmp_path, case):
    make, expected = BAD_MESHES[case]
    message = _refusal(_rig(tmp_path, _widget(make(tmp_path))))
    assert message.startswith(f"{tmp_path / 'rig.yaml'}: {expected.format(dir=tmp_path)}"), message


def test_a_mesh_over_the_triangle_bound_is_refused_before_it_is_decomposed(tmp_path):
    fine = trimesh.creation.icosphere(subdivisions=6, radius=50.0)  # 81,920 triangles
    fine.export(tmp_path / "scan.ply")
    message = _refusal(_rig(tmp_path, _widget("scan.ply")))
    assert f"objects[2].mesh: {tmp_path}/scan.ply: 81920 triangles is over the bound of 50000 " \
           "(lapp_data.bounds.MAX_MESH_FACES)" in message, message


def test_a_mesh_in_millimetres_is_refused_saying_so(tmp_path):
    message = _refusal(_rig(tmp_path, _widget(_box(tmp_path), scale=1.0)))
    assert "objects[2].mesh:" in message and "80 x 60 x 100 m, over 1 m" in message
    assert message.endswith("looks like millimetres: set scale: 0.001"), message
    tiny = _refusal(_rig(tmp_path, _widget(_box(tmp_path, extents=(2.0, 3.0, 4.0)))))  # 4 mm at scale 0.001
    assert "objects[2].mesh:" in tiny and "under 0.01 m" in tiny and "set scale" not in tiny


NAME_CASES = {
    "held-out class": ({"name": "mug"}, "objects[2].name: 'mug' names the held-out class 'mug'"),
    "held-out synonym": ({"synonyms": ["cup"]}, "objects[2].synonyms[0]: 'cup' names the held-out class 'mug'"),
    "catalog name": ({"name": "Duck"}, "objects[2].name: 'duck' already names the catalog category 'duck'"),
    "comma": ({"name": "box, small"}, "objects[2].name: 'box, small' holds a comma"),
    "colour": ({"colour": "orange"}, "objects[2].colour: 'orange' is not one of red"),
    "rgb 0..255": ({"colour": [200, 100, 0]},
                   "objects[2].colour: RGB values must lie in 0..1, got [200.0, 100.0, 0.0]: divide 0..255 values by 255"),
    "scale": ({"scale": -1}, "objects[2].scale: must be a positive number"),
    "up": ({"up": "x"}, "objects[2].up: 'x' is not one of 'z', 'y'"),
    "unknown field": ({"color": "red"}, "objects[2]: unknown field(s) color for UserObject"),
}


@pytest.mark.parametrize("case", NAME_CASES)
def test_a_bad_entry_is_one_line_naming_the_field(tmp_path, case):
    fields, expected = NAME_CASES[case]
    message = _refusal(_rig(tmp_path, _widget(_box(tmp_path), **fields)))
    assert message == f"{tmp_path / 'rig.yaml'}: {expected}" or message.startswith(
        f"{tmp_path / 'rig.yaml'}: {expected}"), message


def test_one_name_is_one_object(tmp_path):
    mesh = _box(tmp_path)
    twice = _refusal(_rig(tmp_path, _widget(mesh), _widget(mesh, colour="red")))
    assert "objects[3].name: 'widget box' is given twice with different fields" in twice
    shared = _refusal(_rig(tmp_path, _widget(mesh), {"name": "other box", "mesh": mesh, "scale": 0.001,
                                                      "synonyms": ["widget"]}))
    assert "objects[3]: 'other box' shares the phrase 'widget' with 'widget box'" in shared
    two_copies = load_rig(_rig(tmp_path, _widget(mesh), _widget(mesh)))
    assert two_copies.object_names.count("widget box") == 2


def test_rigs_given_together_must_agree_on_their_objects(tmp_path):
    from lapp_sim.rig import read_rigs

    mesh = _box(tmp_path)
    first = _rig(tmp_path, _widget(mesh), name="a.yaml")
    assert [r.object_names for r in read_rigs([first, first])] == [("mustard", "spam", "widget box")] * 2
    clear_user_categories()
    other = _rig(tmp_path, _widget(mesh, colour="red"), name="b.yaml")
    with pytest.raises(RigError, match=rf"^{tmp_path}/b.yaml: objects\[2\].name: 'widget box' is also defined, "
                                       rf"differently, by {tmp_path}/a.yaml"):
        read_rigs([first, other])
    clear_user_categories()
    sharing = _rig(tmp_path, {"name": "gizmo", "mesh": mesh, "scale": 0.001, "synonyms": ["widget"]}, name="c.yaml")
    with pytest.raises(RigError, match=rf"^{tmp_path}/c.yaml: objects: vocabulary: phrase 'widget' names both"):
        read_rigs([first, sharing])


def test_sim_render_refuses_a_bad_mesh_in_one_line_and_writes_nothing(tmp_path, capsys):
    rig = _rig(tmp_path, _widget(_box(tmp_path), scale=1.0))
    assert sim_render.main(["--split", "twin", "--rig", str(rig), "--scenes", "1", "--out", str(tmp_path / "out")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].startswith(f"error: {rig}: objects[2].mesh: ") and "looks like millimetres" in err[-1]
    assert not (tmp_path / "out").exists() or not list((tmp_path / "out").iterdir())


def test_twin_scenes_show_the_mesh_and_their_shards_speak_its_words(tmp_path, capsys):
    """Two twin scenes of a rig holding only the user's box and the spam: the box is drawn in its colour
    where its segmentation says, its labels come from its collision parts, and build_shards and validate
    given the rig label prompts by its name (without the rig, its scenes are skipped as unknown words)."""
    data = yaml.safe_load(DEFAULT_RIG.read_text())
    data["objects"] = ["spam", _widget(_box(tmp_path))]
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(data))
    out = tmp_path / "twin"
    assert sim_render.main(["--split", "twin", "--rig", str(rig), "--scenes", "2", "--states-per-scene", "12",
                            "--depth-noise", "none", "--out", str(out)]) == 0
    for path in sorted(out.glob("*.mcap")):
        episode = read_episode(path)
        index = list(episode.scene.categories).index("widget box")
        assert episode.scene.objects[index].colour == "blue"
        image = episode.images[0]
        mask = image.segmentation == index + 1
        assert mask.sum() > 50  # in view, drawn from its mesh
        rgb = np.asarray(Image.open(io.BytesIO(image.data)).convert("RGB"), dtype=float)[mask].mean(axis=0)
        assert rgb[2] > rgb[0] and rgb[2] > rgb[1], rgb  # blue
    shards = tmp_path / "shards"
    clear_user_categories()  # sim_render read the rig in this process; a build_shards process would not have
    assert build_shards.main(["--episodes", str(out), "--out", str(shards)]) == 1
    assert "unknown object phrase 'widget box'" in capsys.readouterr().err
    clear_user_categories()
    assert build_shards.main(["--episodes", str(out), "--rig", str(rig), "--out", str(shards)]) == 0
    card = yaml.safe_load((shards / "manifest.json").read_text())
    assert card["vocabulary"]["widget box"]["synonyms"] == ["widget"]
    assert card["vocabulary"]["widget box"]["split"] == "real_twin"
    clear_user_categories()
    assert validate.main([str(shards), "--rig", str(rig)]) == 0
    samples = LappDataset.open(shards).samples(columns=["prompt"]).column("prompt").to_pylist()
    assert any("widget box" in prompt for prompt in samples)
