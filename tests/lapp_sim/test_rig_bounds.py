"""A rig's sizes are bounded and its objects kept to classes training may see (issue 25).

``render_size: [64000, 48000]`` was accepted and the renderer crashed (exit 139, no message); a rig
listing a held-out class (``mug``) put that class into the twin training data without a word. Both
are now a ``RigError`` naming the file, the field and the value, before anything renders.
"""

from __future__ import annotations

import pytest
import yaml

from lapp_data.bounds import MAX_IMAGE_SIDE
from lapp_sim.catalog import categories_in_split
from lapp_sim.rig import RigError, load_rig
from pipelines import sim_render
from tests.support.paths import DEFAULT_RIG


def _rig_file(tmp_path, change) -> str:
    data = yaml.safe_load(DEFAULT_RIG.read_text())
    change(data)
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_a_render_size_over_the_bound_is_refused_naming_the_field(tmp_path):
    path = _rig_file(tmp_path, lambda d: d["camera"].update(render_size=[64000, 48000]))
    with pytest.raises(RigError) as raised:
        load_rig(path)
    assert str(raised.value) == (f"{path}: camera.render_size[0]: 64000 px is over the bound of "
                                 f"{MAX_IMAGE_SIDE.limit} (lapp_data.bounds.MAX_IMAGE_SIDE)")


def test_calibrated_intrinsics_over_the_bound_are_refused(tmp_path):
    def huge(data):
        data["camera"]["intrinsics"].update(width=64000, height=48000, cx=32000.0, cy=24000.0)
        data["camera"]["render_size"] = [320, 240]

    path = _rig_file(tmp_path, huge)
    with pytest.raises(RigError, match=r"camera\.intrinsics\.width: 64000 px is over the bound"):
        load_rig(path)


def test_the_largest_render_size_within_the_bound_loads(tmp_path):
    side = MAX_IMAGE_SIDE.limit
    rig = load_rig(_rig_file(tmp_path, lambda d: d["camera"].update(render_size=[side, side * 3 // 4])))
    assert rig.camera.render_size == (side, side * 3 // 4)


def test_a_rig_listing_a_held_out_class_is_refused(tmp_path):
    assert "mug" in {c.name for c in categories_in_split("held_out")}
    path = _rig_file(tmp_path, lambda d: d.update(objects=["spam", "mug"]))
    with pytest.raises(RigError) as raised:
        load_rig(path)
    assert str(raised.value).startswith(f"{path}: objects[1]: 'mug' is a held-out class")


def test_sim_render_refuses_the_rig_before_rendering(tmp_path, capsys):
    path = _rig_file(tmp_path, lambda d: d["camera"].update(render_size=[64000, 48000]))
    out = tmp_path / "out"
    assert sim_render.main(["--split", "twin", "--rig", str(path), "--scenes", "1", "--out", str(out)]) == 1
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "camera.render_size[0]: 64000 px is over the bound" in errors[0]
    assert not list(out.glob("*.mcap"))
