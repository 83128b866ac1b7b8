"""planning.run and plan_eval with counts and settings files past their bounds (issue 25): one line,
exit 1, nothing written. ``--problems 1000000000`` built its job list up front (``MemoryError``; more
hung), and a settings file nested 100,000 deep broke the JSON reader with ``RecursionError``."""

from __future__ import annotations

import pytest

from lapp_data.bounds import MAX_PROBLEMS
from lapp_data.specs import SpecError
from planning import plan_eval, run
from planning.run_config import RunConfig

TASK = ("--task", "reach_1lang", "--planner", "trajopt", "--collision", "ground_truth")


def _one_error_line(capsys) -> str:
    errors = [line for line in capsys.readouterr().err.splitlines() if line.startswith("error:")]
    assert len(errors) == 1, errors
    return errors[0]


@pytest.mark.parametrize("command", ["run", "plan_eval"])
def test_problems_over_the_bound_are_one_line_and_nothing_is_planned(command, tmp_path, capsys):
    main, args = (run.main, list(TASK)) if command == "run" else (plan_eval.main, [])
    out = tmp_path / "out"
    assert main([*args, "--problems", "1000000000", "--out", str(out)]) == 1
    assert _one_error_line(capsys) == (f"error: --problems: problems: 1000000000 problems is over the bound of "
                                       f"{MAX_PROBLEMS.limit} (lapp_data.bounds.MAX_PROBLEMS) "
                                       f"(-v shows the traceback)")
    assert not out.exists()


def test_the_bound_holds_for_settings_built_in_code():
    RunConfig(problems=MAX_PROBLEMS.limit)
    with pytest.raises(SpecError, match="problems: .* is over the bound"):
        RunConfig(problems=MAX_PROBLEMS.limit + 1)


def test_a_settings_file_nested_100000_deep_is_one_line(tmp_path, capsys):
    config = tmp_path / "settings.json"
    config.write_text('{"trajopt": ' + "[" * 100_000 + "]" * 100_000 + "}")
    out = tmp_path / "out"
    assert run.main([*TASK, "--config", str(config), "--out", str(out)]) == 1
    assert _one_error_line(capsys).startswith(f"error: --config {config}: nesting: ")
    assert not out.exists()
