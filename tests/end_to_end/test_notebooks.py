"""The notebooks run, end to end, on outputs the real stages make from tiny data, so they never rot.

Each notebook is executed by ``pipelines.notebooks`` in a fresh kernel of this interpreter, with
its default parameters, in a folder laid out as ``make run`` leaves a checkout
(``tests/support/small_outputs.py``): a cell that raises fails the test, and so does a plot without a
title or axis labels (``show`` in ``notebooks/_lapp_nb.py`` refuses it).
"""

from __future__ import annotations

import importlib.util
import json
import re

import nbformat
import pytest

from lapp_model.evaluation.sim2real import TABLE5_ROWS
from pipelines import notebooks as runner
from tests.support.paths import NOTEBOOKS
from tests.support.small_outputs import TRAIN_RUN, make_small_outputs

DATASET, TRAINING, PLANNING = (NOTEBOOKS / f"{name}.ipynb" for name in ("01_dataset", "02_training", "03_planning"))


def _helpers():
    spec = importlib.util.spec_from_file_location("_lapp_nb", NOTEBOOKS / "_lapp_nb.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _sections(tables_md: str) -> dict[str, str]:
    """``tables.md`` by numbered section, read the way the training notebook reads it."""
    return _helpers().tables_md_sections(tables_md)


def _text(executed) -> str:
    """Every text and Markdown output of the executed notebook."""
    parts = []
    for cell in executed.notebook.cells:
        for out in cell.get("outputs", []):
            parts.append(out.get("text", ""))
            parts += [str(v) for k, v in out.get("data", {}).items() if k in ("text/markdown", "text/plain")]
    return "\n".join(parts)


@pytest.fixture(scope="module")
def checkout(tmp_path_factory, sim2real_shards):
    return make_small_outputs(tmp_path_factory.mktemp("notebook_outputs"), sim2real_shards)


def test_the_committed_notebooks_are_clean_and_parameterised():
    paths = sorted(NOTEBOOKS.glob("*.ipynb"))
    assert paths == sorted([DATASET, TRAINING, PLANNING])
    for path in paths:
        nb = nbformat.read(str(path), as_version=4)
        nbformat.validate(nb)
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert cell.outputs == [] and cell.execution_count is None, f"{path}: commit it without outputs"
        assert runner.notebook_parameters(nb, path), f"{path}: no parameters"


def test_parameters_are_typed_and_injected_after_the_parameters_cell(tmp_path):
    nb = nbformat.read(str(DATASET), as_version=4)
    defaults = runner.notebook_parameters(nb, DATASET)
    assert defaults["shards"] == "datasets/shards" and defaults["images_per_split"] == 1
    given = runner.with_parameters(nb, {"images_per_split": 2, "shards": "x"}, DATASET)
    at = runner.parameters_cell(given, DATASET)
    assert given.cells[at + 1].metadata["tags"] == [runner.INJECTED_TAG]
    assert "images_per_split = 2\n" in given.cells[at + 1].source and "shards = 'x'\n" in given.cells[at + 1].source
    assert len(given.cells) == len(nb.cells) + 1 and runner.with_parameters(nb, {}, DATASET).cells == nb.cells
    with pytest.raises(runner.NotebookError, match="no parameter nope"):
        runner.with_parameters(nb, {"nope": 1}, DATASET)
    for wrong in ("2", True, 2.0):
        with pytest.raises(runner.NotebookError, match="parameter images_per_split: expected int"):
            runner.with_parameters(nb, {"images_per_split": wrong}, DATASET)
    assert runner.parse_value("x", "false", True, "nb") is False and runner.parse_value("x", "3", 1.0, "nb") == 3.0
    with pytest.raises(runner.NotebookError, match="expected int"):
        runner.parse_value("x", "three", 1, "nb")
    bad = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell("a = f(1)", metadata={"tags": ["parameters"]})])
    with pytest.raises(runner.NotebookError, match="line 1: a is not a literal"):
        runner.notebook_parameters(bad, tmp_path / "bad.ipynb")


def test_a_plot_without_title_or_labels_is_refused():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    nb = _helpers()
    fig, (left, right) = plt.subplots(1, 2)
    left.plot([0, 1], [1, 2])
    shown = right.imshow([[0, 1], [2, 3]])
    fig.colorbar(shown, ax=right)
    with pytest.raises(nb.UnreadablePlot) as refused:
        nb.check_readable(fig)
    assert str(refused.value) == ("panel 0: no title; panel 0: no x label; panel 0: no y label; panel 1: no title; "
                                  "colour bar 2: no label (what and which unit)")
    left.set(title="t", xlabel="x (m)", ylabel="y (m)")
    right.set_title("an image needs no axis labels")
    fig.axes[2].set_ylabel("depth (mm)")
    nb.check_readable(fig)
    plt.close(fig)


@pytest.mark.slow
def test_the_dataset_notebook(checkout):
    done = runner.execute(DATASET, {"path_goals": 2, "path_states": 12}, cwd=checkout)
    assert done.figures == 3  # label balance, camera frames, the sampled path
    text = _text(done)
    assert re.search(r"`datasets/sim_train/sim-train-s3-\d+\.mcap` \| `/camera/color`", text), text  # Foxglove's table
    assert "not found here" not in text and "`/camera/depth` (foxglove.RawImage, 1)" in text
    assert "evenly spread states touch an object" in text


@pytest.mark.slow
def test_the_training_notebook_with_and_without_a_table_5(checkout, tmp_path):
    """Table 5 as the evaluation writes it (``outputs/eval``: ``metrics["sim2real"]`` and the section
    ``## 5.`` of ``tables.md``) is shown and plotted; an evaluation run without ``--sim2real-shards``
    gives the notebook's note instead."""
    from lapp_model.evaluation import cli as evaluate

    metrics = json.loads((checkout / "outputs/eval/metrics.json").read_text())
    assert "sim2real" in metrics and set(metrics["sim2real"]["models"]) == set(TABLE5_ROWS)
    table5 = _sections((checkout / "outputs/eval/tables.md").read_text())["5"]
    done = runner.execute(TRAINING, {"train_runs": TRAIN_RUN}, cwd=checkout)
    assert done.figures == 6  # curves, Tables 1 to 4, and Table 5's accuracies
    text = _text(done)
    assert table5.splitlines()[0] in text and all(f"| {row}, twin test (acc) |" in text for row in TABLE5_ROWS)
    assert "Table 5 (sim-to-real) is not in" not in text

    without = tmp_path / "eval"
    models = checkout / "models"
    assert evaluate.main(["--model", str(models / "tiny"), "--baseline", str(models / "tiny_baseline"),
                          "--point-checker", "--shards", str(checkout / "datasets/shards"), "--out", str(without)]) == 0
    assert "sim2real" not in json.loads((without / "metrics.json").read_text())
    done = runner.execute(TRAINING, {"train_runs": TRAIN_RUN, "metrics": str(without / "metrics.json"),
                                     "tables": str(without / "tables.md")}, cwd=checkout)
    assert done.figures == 5  # curves, Tables 1 to 4
    assert "Table 5 (sim-to-real) is not in" in _text(done)


@pytest.mark.slow
def test_the_planning_notebook_and_its_html_page(checkout, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(checkout)
    out = tmp_path / "pages"
    assert runner.main([str(PLANNING), "--out", str(out)]) == 0
    page = (out / "03_planning.html").read_text()
    assert len(re.findall(r"<img [^>]*src=\"data:image/png;base64,", page)) == 3  # success, plan time, the replay
    assert "rerun " in page and ".rrd" in page
    assert not re.findall(r"<(?:script|link)[^>]+(?:src|href)=\"https?://", page), "the page fetches from the network"

    capsys.readouterr()
    assert runner.main([str(PLANNING), "--out", str(out), "--param", "shards=x"]) == 1
    assert "--param shards: none of" in capsys.readouterr().err


@pytest.mark.slow
def test_a_cell_that_raises_is_one_line_and_writes_no_page(tmp_path, capsys):
    notebook = tmp_path / "broken.ipynb"
    nbformat.write(nbformat.v4.new_notebook(cells=[
        nbformat.v4.new_code_cell("table = 'results.json'", metadata={"tags": ["parameters"]}),
        nbformat.v4.new_code_cell("rows = open(table).read()")]), str(notebook))
    assert runner.main([str(notebook), "--out", str(tmp_path / "pages"), "--param", "table=nowhere.json"]) == 1
    err = capsys.readouterr().err
    assert f"error: {notebook}: cell 2 (rows = open(table).read()) raised FileNotFoundError:" in err
    assert "nowhere.json" in err and len(err.strip().splitlines()) == 1
    assert list((tmp_path / "pages").iterdir()) == []
