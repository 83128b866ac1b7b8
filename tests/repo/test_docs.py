"""Every repository path and module the docs name exists.

The Markdown docs (``README.md``, ``docs/*.md``, ``datasets/README.md``,
``planning/README.md``) and the module docstrings name files (``lapp_data/files.py``,
``configs/laco_rgb_quick.yaml``) and modules (``lapp_data.shards.assign_split``,
``python -m pipelines.validate``). Files get renamed and split; this test finds the
references that were left behind, so a reader never follows a name to nothing.

What counts as a reference: a backticked span (each word of it), a Markdown link target,
and each word of a fenced code block, when it looks like a repository path (it contains a
``/`` or ends in ``.py``, ``.md``, ``.yaml``, ``.yml``, ``.json`` or ``.toml``, and its
first part is a top-level file or folder of the repository) or a dotted module name under
one of the repository's packages. Not checked: what the pipeline writes (``outputs/``,
``models/``, the DVC-made folders under ``datasets/``) and placeholders (``<...>``, ``NAME``,
``{...}``, ``$VAR``); a ``*`` pattern must match at least one file. Markdown links are
relative to the file that holds them, everything else to the repository root.
"""

from __future__ import annotations

import ast
import re
from dataclasses import dataclass
from pathlib import Path

import pytest
from tests.support.paths import ROOT


MARKDOWN = ("README.md", "datasets/README.md", "planning/README.md", "docs/*.md")
"""The Markdown docs (patterns relative to the repository root)."""
NOT_PART_OF_THE_REPOSITORY = {".git", ".venv", ".pytest_cache", ".ruff_cache", "__pycache__", "build", "dist"}
GENERATED = ("outputs/", "models/", "datasets/shards", "datasets/sim_", "datasets/real", "datasets/proxy_real",
             "planning/example_data")
"""Written by the pipeline (DVC outputs), so absent from a fresh clone."""
GENERATED_NAMES = {"tables.md", "success_table.md"}
"""Markdown files the pipeline writes (``lapp_model.evaluation.cli``, ``planning.run``), named alone."""
PLACEHOLDER = re.compile(r"[<>{}$…]|\.\.\.|\bNAME\b|\bPID\b|\bNNNNN\b")
PATH_SUFFIXES = (".py", ".md", ".yaml", ".yml", ".json", ".toml")
STRIP = "\"'()[],;:.!?"

_FENCE = re.compile(r"^```[^\n]*\n(.*?)^```", re.MULTILINE | re.DOTALL)
_INLINE = re.compile(r"`+([^`\n]+?)`+")
_LINK = re.compile(r"\]\(([^)\s]+)\)")
_DOTTED = re.compile(r"^[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)+$")
_LINE_SUFFIX = re.compile(r":\d+(?::\d+)?$")
_BARE_MARKDOWN = re.compile(r"(?<![\w/.\-])[\w./\-]*\w\.md\b")
"""A Markdown file named in plain prose (``see CHANGES.md``), outside backticks."""


def top_level() -> set[str]:
    return {p.name for p in ROOT.iterdir() if p.name not in NOT_PART_OF_THE_REPOSITORY}


def packages() -> set[str]:
    return {p.parent.name for p in ROOT.glob("*/__init__.py")}


@dataclass(frozen=True)
class Reference:
    token: str
    where: str
    relative_to: Path  # the folder a link is relative to; ROOT otherwise


def _clean(word: str) -> str:
    word = word.strip().strip(STRIP)
    if "=" in word:  # --out=configs/x.yaml
        word = word.rsplit("=", 1)[1]
    word = _LINE_SUFFIX.sub("", word.split("#", 1)[0])
    return word.strip(STRIP).rstrip("/")


def markdown_references(text: str, where: str, folder: Path) -> list[Reference]:
    """The references in Markdown ``text`` (from ``where``), its links relative to ``folder``."""
    refs = []
    for block in _FENCE.findall(text):
        refs += [Reference(_clean(w), where, ROOT) for w in block.split()]
    prose = _FENCE.sub("", text)
    for span in _INLINE.findall(prose):
        refs += [Reference(_clean(w), where, ROOT) for w in span.split()]
    refs += _bare_markdown(_LINK.sub("](", _INLINE.sub("", prose)), where)
    for target in _LINK.findall(prose):
        if not re.match(r"^[a-z]+:", target):  # http:, https:, mailto:
            refs.append(Reference(_clean(target), where, folder))
    return [r for r in refs if r.token]


def _bare_markdown(prose: str, where: str) -> list[Reference]:
    return [Reference(name, where, ROOT) for name in _BARE_MARKDOWN.findall(prose)]


def docstring_references(path: Path) -> list[Reference]:
    """The references in every docstring of a Python file (module, classes, functions)."""
    tree = ast.parse(path.read_text(encoding="utf-8"))
    where = str(path.relative_to(ROOT))
    refs = []
    for node in ast.walk(tree):
        if not isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        docstring = ast.get_docstring(node, clean=False) or ""
        refs += [Reference(_clean(w), where, ROOT) for span in _INLINE.findall(docstring) for w in span.split()]
        refs += _bare_markdown(_INLINE.sub("", docstring), where)
    return [r for r in refs if r.token]


def _defined_names(module: Path) -> set[str] | None:
    """Names a module defines at top level (``None``: it has a module ``__getattr__``, so any)."""
    names: set[str] = set()

    def visit(body):
        for node in body:
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                names.add(node.name)
            elif isinstance(node, ast.Assign):
                names.update(t.id for t in node.targets if isinstance(t, ast.Name))
            elif isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
                names.add(node.target.id)
            elif isinstance(node, (ast.Import, ast.ImportFrom)):
                names.update((a.asname or a.name).split(".")[0] for a in node.names)
            elif isinstance(node, (ast.If, ast.Try)):
                visit(node.body)
                visit(getattr(node, "orelse", []))
                for handler in getattr(node, "handlers", []):
                    visit(handler.body)

    visit(ast.parse(module.read_text(encoding="utf-8")).body)
    return None if "__getattr__" in names else names


def module_problem(token: str) -> str | None:
    """Why ``a.b.c`` names no module or no top-level name of one (``None``: it does)."""
    parts = token.split(".")
    here = ROOT
    for i, part in enumerate(parts):
        if (here / part / "__init__.py").is_file():
            here = here / part
            continue
        if (here / f"{part}.py").is_file():
            module, rest = here / f"{part}.py", parts[i + 1:]
        else:
            module, rest = here / "__init__.py", parts[i:]
        if not rest:
            return None
        names = _defined_names(module)
        if names is None or rest[0] in names:
            return None
        return f"{'.'.join(parts[:i + (module.name != '__init__.py')])} defines no {rest[0]!r}"
    return None


def problem(ref: Reference, known: set[str], package_names: set[str]) -> str | None:
    """Why ``ref`` does not resolve, or ``None`` (also for anything that is not a reference)."""
    token = ref.token
    if PLACEHOLDER.search(token) or token.startswith("/"):  # an absolute name is a topic, not a repo path
        return None
    if _DOTTED.match(token) and token.split(".")[0] in package_names and not token.endswith(PATH_SUFFIXES):
        return module_problem(token)
    if token.endswith(".md") and "/" not in token:  # a doc named by its file name alone
        return None if token in markdown_names() else f"{token}: no Markdown file of that name"
    if not ("/" in token or token.endswith(PATH_SUFFIXES)):
        return None
    target = (ref.relative_to / token).resolve()
    if not target.is_relative_to(ROOT):
        return f"{token}: outside the repository"
    relative = target.relative_to(ROOT).as_posix()
    if relative.split("/")[0] not in known or relative.startswith(GENERATED) or relative in GENERATED:
        return None
    if "*" in relative:
        return None if any(ROOT.glob(relative)) else f"{token}: matches no file"
    return None if target.exists() else f"{token}: no such file or folder"


def dangling(refs: list[Reference]) -> list[str]:
    known, package_names = top_level(), packages()
    found = {f"{ref.where}: {why}" for ref in refs if (why := problem(ref, known, package_names))}
    return sorted(found)


def markdown_names() -> set[str]:
    """File names of the repository's Markdown files, and of those the pipeline writes."""
    return {p.name for p in ROOT.rglob("*.md") if not NOT_PART_OF_THE_REPOSITORY & set(p.parts)} | GENERATED_NAMES


def markdown_files() -> list[Path]:
    return sorted({p for pattern in MARKDOWN for p in ROOT.glob(pattern)})


def python_files() -> list[Path]:
    return sorted(p for name in packages() | {"benchmarks", "tests"} for p in (ROOT / name).rglob("*.py")
                  if "__pycache__" not in p.parts)


@pytest.mark.parametrize("doc", [str(p.relative_to(ROOT)) for p in markdown_files()])
def test_every_path_and_module_a_markdown_doc_names_exists(doc):
    path = ROOT / doc
    problems = dangling(markdown_references(path.read_text(encoding="utf-8"), doc, path.parent))
    assert not problems, "dangling references:\n" + "\n".join(problems)


def test_every_path_and_module_a_module_docstring_names_exists():
    problems = dangling([ref for path in python_files() for ref in docstring_references(path)])
    assert not problems, "dangling references:\n" + "\n".join(problems)


def test_the_docs_named_in_the_readme_are_all_checked():
    assert {"README.md", "datasets/README.md", "planning/README.md", "docs/ARCHITECTURE.md"} <= {
        str(p.relative_to(ROOT)) for p in markdown_files()}


def test_a_dangling_path_or_module_is_reported_and_placeholders_are_not():
    text = ("See `lapp_data/files.py`, `lapp_data/no_such_module.py` and [arch](ARCHITECTURE.md), [gone](GONE.md).\n"
            "Modules: `lapp_data.files.write_json_atomic`, `lapp_data.files.no_such_function`, `lapp_data.gone`.\n"
            "Placeholders and outputs: `models/NAME/`, `outputs/eval/tables.md`, `<dir>/x.py`, `datasets/shards`.\n"
            "Patterns: `tests/repo/test_docs*.py`, `tests/test_nothing_*.py`; a [site](https://example.org/a/b.md).\n"
            "```bash\npython -m pipelines.validate DIR --config configs/laco_rgb_quick.yaml\n"
            "python -m pipelines.no_such_stage --out=configs/gone.yaml\n```\n")
    problems = dangling(markdown_references(text, "probe.md", ROOT / "docs"))  # as if it were docs/probe.md
    report = "\n".join(problems)
    for bad in ("lapp_data/no_such_module.py", "GONE.md", "no_such_function", "lapp_data defines no 'gone'",
                "tests/test_nothing_*.py", "pipelines defines no 'no_such_stage'", "configs/gone.yaml"):
        assert bad in report, f"{bad} not reported in:\n{report}"
    assert len(problems) == 7, report
