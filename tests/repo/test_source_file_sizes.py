"""No source file of the five packages is over 500 lines: a file that long holds several jobs.

A long file is split by job (issue 24 split the rosbag reader, the evaluation, the training
module and the planning problems this way); the limit keeps the next one from growing back.
"""

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("lapp_data", "lapp_sim", "lapp_model", "pipelines", "planning")
MAX_LINES = 500


def long_files(root: Path = ROOT, limit: int = MAX_LINES) -> list[str]:
    found = []
    for package in PACKAGES:
        for path in sorted((root / package).rglob("*.py")):
            lines = len(path.read_text(encoding="utf-8").splitlines())
            if lines > limit:
                found.append(f"{path.relative_to(root)}: {lines} lines")
    return found


def test_no_source_file_is_over_500_lines():
    found = long_files()
    assert not found, f"split these by job (over {MAX_LINES} lines):\n" + "\n".join(found)


def test_the_check_counts_lines(tmp_path):
    (tmp_path / "lapp_data").mkdir()
    (tmp_path / "lapp_data" / "big.py").write_text("x = 1\n" * 6)
    assert long_files(tmp_path, limit=5) == ["lapp_data/big.py: 6 lines"]
    assert long_files(tmp_path, limit=6) == []
