"""Where pyrealsense2 is absent (pyproject.toml's marker leaves it out where PyPI has no wheel: macOS,
aarch64), what needs it says so in one line before anything is written, and what does not still works.

The module is hidden by a ``None`` in ``sys.modules`` (``import pyrealsense2`` then raises ImportError),
so this runs whether or not it is installed."""

from __future__ import annotations

import sys

import pytest

from lapp_data.realsense import RealSenseError, import_pyrealsense2
from lapp_data.realsense import frames as realsense_frames
from pipelines import ingest_real, make_proxy_real
from tests.support.paths import DEFAULT_RIG

ARGS = ["--rig", str(DEFAULT_RIG), "--scenes", "1", "--frames-per-scene", "1", "--states-per-scene", "3"]


@pytest.fixture
def no_pyrealsense2(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)


def test_make_proxy_real_db3_says_in_one_line_that_it_needs_pyrealsense2(no_pyrealsense2, tmp_path, capsys):
    out = tmp_path / "db3"
    assert make_proxy_real.main([*ARGS, "--format", "db3", "--out", str(out)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: make_proxy_real --format db3 (--format bag needs none): pyrealsense2 is not usable")
    assert "\n" not in err and not out.exists()


def test_ingest_real_with_librealsense_says_it_once(no_pyrealsense2, tmp_path, capsys):
    (tmp_path / "in").mkdir()
    assert ingest_real.main(["--input", str(tmp_path / "in"), "--out", str(tmp_path / "out"),
                             "--reader", "librealsense"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ingest_real --reader librealsense (the default reader needs none): pyrealsense2")
    assert "\n" not in err and not (tmp_path / "out").exists()


@pytest.mark.parametrize(("machine", "says"), [
    (("linux", "x86_64"), "install it with `pip install pyrealsense2`"),
    (("darwin", "arm64"), "PyPI has no pyrealsense2 wheel for darwin arm64 (only Linux x86_64 and Windows x64)"),
    (("linux", "aarch64"), "PyPI has no pyrealsense2 wheel for linux aarch64"),
])
def test_the_line_says_how_to_get_it_on_this_machine(no_pyrealsense2, monkeypatch, machine, says):
    monkeypatch.setattr(realsense_frames.sys, "platform", machine[0])
    monkeypatch.setattr(realsense_frames.platform, "machine", lambda: machine[1])
    with pytest.raises(RealSenseError, match="^pyrealsense2 is not usable") as raised:
        import_pyrealsense2()
    assert says in str(raised.value) and "\n" not in str(raised.value)


@pytest.mark.slow
def test_the_legacy_bag_needs_no_pyrealsense2(no_pyrealsense2, tmp_path):
    assert make_proxy_real.main([*ARGS, "--format", "bag", "--out", str(tmp_path / "bag")]) == 0
    assert ingest_real.main(["--input", str(tmp_path / "bag"), "--out", str(tmp_path / "real")]) == 0
    assert (tmp_path / "real" / "real_proxy_00000.mcap").is_file()


@pytest.mark.slow
def test_the_pure_reader_ingests_a_db3_without_pyrealsense2(tmp_path, monkeypatch):
    pytest.importorskip("pyrealsense2", reason="writing the .db3 needs librealsense")
    assert make_proxy_real.main([*ARGS, "--format", "db3", "--out", str(tmp_path / "db3")]) == 0
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)
    assert ingest_real.main(["--input", str(tmp_path / "db3"), "--out", str(tmp_path / "real")]) == 0
    assert (tmp_path / "real" / "real_proxy_00000.mcap").is_file()
