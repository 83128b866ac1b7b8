"""Issue 24: an import inside a function is there for a reason, and says so in a comment.

Imports belong at the top of the module. One stays inside a function only when importing it at the
top would cost a light command something (a heavy or optional dependency: torch, pybullet, open_clip,
ray, ...; or a project module that pulls one in), and then a comment says which and why: on the
import's own line(s), on a comment line directly above it, or on the comment line directly above the
first of a group of consecutive imports (on consecutive lines: a blank line ends a group).
A bare pragma (``# noqa: F401``, ``# type: ignore``) is not a reason.
"""

from __future__ import annotations

import ast
import io
import re
import tokenize
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("lapp_data", "lapp_sim", "lapp_model", "pipelines", "planning")
_PRAGMA = re.compile(r"\b(noqa(:\s*[A-Z]+[0-9]*(\s*,\s*[A-Z]+[0-9]*)*)?|type:\s*ignore(\[[^\]]*\])?|"
                     r"pragma:\s*no\s*cover|pylint:\s*\S+|fmt:\s*\S+)")


def _reason(comment: str) -> bool:
    """Whether a comment says something beyond pragmas."""
    text = _PRAGMA.sub("", comment.lstrip("#"))
    return bool(re.search(r"\w", text))


def _comments(source: str) -> dict[int, str]:
    """Line -> the text of the comment on it (every comment, code lines' end comments included)."""
    found: dict[int, str] = {}
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            found[token.start[0]] = token.string
    return found


def _function_import_groups(tree: ast.AST) -> list[list[ast.stmt]]:
    """The imports inside functions (at any depth), as groups of consecutive import statements."""
    groups: list[list[ast.stmt]] = []

    def body_groups(body: list[ast.stmt]) -> None:
        group: list[ast.stmt] = []
        for stmt in body:
            if isinstance(stmt, (ast.Import, ast.ImportFrom)):
                if group and stmt.lineno == group[-1].end_lineno + 1:
                    group.append(stmt)
                else:
                    if group:
                        groups.append(group)
                    group = [stmt]
            else:
                if group:
                    groups.append(group)
                group = []
        if group:
            groups.append(group)

    def visit(node: ast.AST, in_function: bool) -> None:
        if in_function:  # every statement list: a function's, a block's, an except handler's, a case's
            for field in ("body", "orelse", "finalbody"):
                body = getattr(node, field, None)
                if isinstance(body, list) and body and isinstance(body[0], ast.stmt):
                    body_groups(body)
        for child in ast.iter_child_nodes(node):
            visit(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)))

    visit(tree, False)
    return groups


def uncommented_function_imports(source: str, filename: str = "<source>") -> list[str]:
    """``filename:line: import`` for each import inside a function that no comment explains."""
    tree = ast.parse(source, filename=filename)
    comments = _comments(source)
    lines = source.splitlines()

    def own(stmt: ast.stmt) -> bool:
        return any(_reason(comments.get(n, "")) for n in range(stmt.lineno, stmt.end_lineno + 1))

    def above(line: int) -> bool:
        """Whether ``line`` (1-based) is a comment line that gives a reason."""
        return 1 <= line <= len(lines) and lines[line - 1].lstrip().startswith("#") \
            and _reason(comments.get(line, ""))

    problems = []
    for group in sorted(_function_import_groups(tree), key=lambda g: g[0].lineno):
        group_reason = above(group[0].lineno - 1)
        for stmt in group:
            if not (own(stmt) or above(stmt.lineno - 1) or group_reason):
                problems.append(f"{filename}:{stmt.lineno}: {lines[stmt.lineno - 1].strip()}")
    return problems


def test_every_function_level_import_says_why():
    problems = []
    for package in PACKAGES:
        for path in sorted((ROOT / package).rglob("*.py")):
            problems += uncommented_function_imports(path.read_text(encoding="utf-8"),
                                                     str(path.relative_to(ROOT)))
    assert not problems, (
        "imports inside functions without a comment saying why (move them to the top of the module, "
        "or, for a heavy or optional dependency, say which on the line or the line above):\n"
        + "\n".join(problems))


def test_the_checker_flags_an_uncommented_function_level_import():
    source = (
        "import os\n"
        "\n"
        "def f():\n"
        "    import json\n"
        "    return json\n"
        "\n"
        "def g():\n"
        "    import torch  # noqa: F401\n"
        "\n"
        "class C:\n"
        "    def m(self):\n"
        "        if True:\n"
        "            from PIL import Image\n"
        "        return Image\n"
    )
    assert uncommented_function_imports(source, "probe.py") == [
        "probe.py:4: import json", "probe.py:8: import torch  # noqa: F401",
        "probe.py:13: from PIL import Image"]


def test_the_checker_accepts_commented_imports():
    source = (
        "def f():\n"
        "    import torch  # heavy: torch, only for training\n"
        "    # optional: pip install 'lapp[ray]'\n"
        "    import ray\n"
        "    x = 1\n"
        "    # pybullet prints its build time on import\n"
        "    import pybullet\n"
        "    import pybullet_data\n"
        "    from open_clip import (\n"
        "        create_model,  # heavy: open_clip\n"
        "    )\n"
        "    return torch, ray, x, pybullet, pybullet_data, create_model\n"
    )
    assert uncommented_function_imports(source) == []


def test_imports_in_every_kind_of_block_are_seen_once():
    source = (
        "def f(x):\n"
        "    try:\n"
        "        import a\n"
        "    except ImportError:\n"
        "        import b\n"
        "    else:\n"
        "        import c\n"
        "    finally:\n"
        "        import d\n"
        "    match x:\n"
        "        case 1:\n"
        "            import e\n"
        "    while x:\n"
        "        import g\n"
        "    with x:\n"
        "        def inner():\n"
        "            import h\n"
        "import top\n"
    )
    assert [p.split(": ")[1] for p in uncommented_function_imports(source)] == [
        f"import {m}" for m in "abcdegh"]


def test_a_blank_line_ends_a_group():
    source = (
        "def f():\n"
        "    # heavy: PIL, only here\n"
        "    from PIL import Image\n"
        "\n"
        "    import io\n"
    )
    assert uncommented_function_imports(source, "p.py") == ["p.py:5: import io"]
