"""Runs of one config share an output folder; a run of another config refuses (issue 25).

Two ``sim_render`` runs with different configs into one folder both exited 0 and the later one
silently replaced the earlier one's episodes. ``lapp_data.files.config_writers`` is the rule; the
end-to-end case is ``tests/pipelines/test_sim_render_reliability.py``.
"""

from __future__ import annotations

import pytest

from lapp_data.files import WRITER_LOCK_SUFFIX, OutputBusyError, config_writers

MINE, THEIRS = "a" * 64, "b" * 64


def _locks(folder) -> list[str]:
    return sorted(p.name for p in folder.glob(f"*{WRITER_LOCK_SUFFIX}"))


def test_runs_of_one_config_share_the_folder_and_leave_no_lock(tmp_path):
    with config_writers(tmp_path, "sim_render", MINE):
        with config_writers(tmp_path, "sim_render", MINE):
            assert _locks(tmp_path) == [f".sim_render-{MINE[:16]}{WRITER_LOCK_SUFFIX}"]
        assert _locks(tmp_path), "the first run still holds it"
    assert _locks(tmp_path) == []


def test_a_run_of_another_config_refuses_in_one_line_naming_both(tmp_path):
    with config_writers(tmp_path, "sim_render", MINE):
        with pytest.raises(OutputBusyError) as refused:
            with config_writers(tmp_path, "sim_render", THEIRS):
                pytest.fail("entered while another config writes the folder")
        message = str(refused.value)
        assert "\n" not in message and str(tmp_path) in message
        assert MINE[:12] in message and THEIRS[:12] in message
        assert _locks(tmp_path) == [f".sim_render-{MINE[:16]}{WRITER_LOCK_SUFFIX}"]  # the refused one left none
    with config_writers(tmp_path, "sim_render", THEIRS):  # once the first is done, the other config may start
        pass
    assert _locks(tmp_path) == []


def test_another_stage_is_not_in_the_way_and_a_dead_runs_lock_is_removed(tmp_path):
    (tmp_path / f".sim_render-{THEIRS[:16]}{WRITER_LOCK_SUFFIX}").write_bytes(b"")  # a killed run's: unlocked
    with config_writers(tmp_path, "make_proxy_real", THEIRS):
        with config_writers(tmp_path, "sim_render", MINE):
            assert _locks(tmp_path) == sorted([f".make_proxy_real-{THEIRS[:16]}{WRITER_LOCK_SUFFIX}",
                                               f".sim_render-{MINE[:16]}{WRITER_LOCK_SUFFIX}"])
    assert _locks(tmp_path) == []
