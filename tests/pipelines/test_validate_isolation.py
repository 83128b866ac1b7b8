"""validate (issue 25): a corrupt shard among good ones is that shard's one line in the report, and the
shards after it are still checked."""

from __future__ import annotations

import json
import logging
import shutil
from pathlib import Path

import pytest

from pipelines import validate
from tests.support.shards import build_test_dataset

CORRUPT = "images-00001.parquet"


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    """Three shard indices (twelve shard files) of six small scenes."""
    return build_test_dataset(tmp_path_factory.mktemp("validate_isolation"), 4, 2, scenes_per_shard=2)


@pytest.fixture
def copy(dataset, tmp_path) -> Path:
    return Path(shutil.copytree(dataset, tmp_path / "shards"))


def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[:500])


def _run(folder: Path, report: Path, caplog) -> tuple[int, dict, list[str]]:
    with caplog.at_level(logging.INFO):
        rc = validate.main([str(folder), "--report", str(report)])
    errors = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    return rc, json.loads(report.read_text()), errors


def test_a_corrupt_shard_among_good_ones_is_its_one_line(copy, tmp_path, caplog):
    assert len(list(copy.glob("*.parquet"))) == 12
    _truncate(copy / CORRUPT)
    rc, report, errors = _run(copy, tmp_path / "report.json", caplog)
    assert rc == 1
    line = f"{CORRUPT}: sha256 differs from manifest.json (file changed or corrupt)"
    assert report["valid"] is False and report["violations"] == 1 and report["errors"] == [line]
    assert errors == [line, f"{copy}: 1 violation(s)"]


def test_the_shards_after_a_corrupt_one_are_still_checked(copy, tmp_path, caplog):
    """A later shard's own defect (its manifest entry's row count) is found beside the corrupt shard."""
    _truncate(copy / CORRUPT)
    card = json.loads((copy / "manifest.json").read_text())
    (entry,) = [s for s in card["shards"] if s["path"] == "scenes-00002.parquet"]
    entry["rows"] += 1
    (copy / "manifest.json").write_text(json.dumps(card))
    rc, report, _ = _run(copy, tmp_path / "report.json", caplog)
    assert rc == 1
    assert report["errors"] == [f"{CORRUPT}: sha256 differs from manifest.json (file changed or corrupt)",
                                f"scenes-00002.parquet: {entry['rows'] - 1} rows, manifest.json says {entry['rows']}"]
