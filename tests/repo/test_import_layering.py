"""The project's import graph: no cycles, and each package imports only the layers below it.

The graph is read from the source (``ast``), every ``import`` counted, also those inside
functions: a function-level import is a dependency all the same, only a later one.
``from X import Y`` counts as an import of ``X`` (its ``__init__`` runs) and, when ``X.Y`` is
a module, of ``X.Y``; importing ``a.b.c`` is not counted as importing ``a`` or ``a.b``.

Layers (a package may import the ones listed for it, and itself):

- ``lapp_data``: no other project package;
- ``lapp_sim``: ``lapp_data``;
- ``lapp_model``: ``lapp_data``;
- ``pipelines``: ``lapp_data``, ``lapp_sim``;
- ``planning``: ``lapp_data``, ``lapp_sim``, ``lapp_model``.

Nothing imports ``pipelines`` but ``pipelines`` itself, ``benchmarks`` and ``tests``
(``benchmarks`` and ``tests`` are not checked: they may use any layer).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from tests.support.paths import ROOT

PACKAGES = ("lapp_data", "lapp_sim", "lapp_model", "pipelines", "planning")
ALLOWED = {
    "lapp_data": set(),
    "lapp_sim": {"lapp_data"},
    "lapp_model": {"lapp_data"},
    "pipelines": {"lapp_data", "lapp_sim"},
    "planning": {"lapp_data", "lapp_sim", "lapp_model"},
}
MODEL_LEVELS = {"core": 0, "backbones": 0, "rgb": 1, "rgbd": 1, "export": 2, "checker": 2, "inputs": 2,
                "training": 3, "evaluation": 3}
"""Inside ``lapp_model``: what both models share (``core``, ``backbones``), the two models, what reads
a model or a dataset (the export format, the point checker, the model inputs), then the jobs
(training, evaluation). A part imports only lower levels: the two models never each other, nothing
imports ``training`` or ``evaluation`` but the package's command line (``__main__``) and face
(``__init__``, whose names load lazily)."""


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules() -> dict[str, Path]:
    """Every module of the project packages: dotted name -> file."""
    return {_module_name(p): p for package in PACKAGES for p in sorted((ROOT / package).rglob("*.py"))}


def imports(name: str, path: Path, modules: dict[str, Path]) -> dict[str, int]:
    """Project modules ``name`` imports (anywhere in the file) -> the line of the first such import."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    found: dict[str, int] = {}
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]

    def add(target: str, line: int) -> None:
        if target in modules and target != name:
            found.setdefault(target, line)

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(alias.name, node.lineno)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                source = ".".join(base + ([node.module] if node.module else []))
            else:
                source = node.module or ""
            add(source, node.lineno)
            for alias in node.names:
                add(f"{source}.{alias.name}", node.lineno)
    return found


def import_graph() -> dict[str, dict[str, int]]:
    modules = project_modules()
    return {name: imports(name, path, modules) for name, path in modules.items()}


def find_cycles(graph: dict[str, dict[str, int]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    components: list[list[str]] = []
    counter = 0

    def visit(root: str) -> None:  # iterative, so a deep graph cannot hit the recursion limit
        nonlocal counter
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            for child in children:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                    break
                if child in on_stack:
                    low[node] = min(low[node], index[child])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[node])
                if low[node] == index[node]:
                    component = []
                    while True:
                        member = stack.pop()
                        on_stack.discard(member)
                        component.append(member)
                        if member == node:
                            break
                    if len(component) > 1:
                        components.append(sorted(component))

    for name in sorted(graph):
        if name not in index:
            visit(name)
    return sorted(components)


def _describe_cycle(graph: dict[str, dict[str, int]], component: list[str]) -> str:
    members = set(component)
    edges = [f"{a} -> {b} (line {graph[a][b]})" for a in component for b in sorted(graph[a]) if b in members]
    return f"cycle among {', '.join(component)}: " + "; ".join(edges)


def layering_violations(graph: dict[str, dict[str, int]]) -> list[str]:
    problems = []
    for name, targets in sorted(graph.items()):
        package = name.split(".")[0]
        for target, line in sorted(targets.items()):
            other = target.split(".")[0]
            if other != package and other not in ALLOWED[package]:
                problems.append(f"{name} (line {line}) imports {target}: {package} may import "
                                f"{', '.join(sorted(ALLOWED[package])) or 'no other project package'}")
    return problems


def test_the_walker_reads_function_bodies_and_from_imports(tmp_path):
    source = tmp_path / "probe.py"
    source.write_text("def f():\n    from lapp_data.files import tmp_path\n"
                      "    from lapp_sim import catalog\n")
    modules = project_modules()
    found = imports("probe", source, modules)
    assert {"lapp_data.files", "lapp_sim", "lapp_sim.catalog"} <= set(found)


def test_no_import_cycles():
    graph = import_graph()
    cycles = [_describe_cycle(graph, c) for c in find_cycles(graph)]
    assert not cycles, "import cycles (function-level imports counted):\n" + "\n".join(cycles)


def test_packages_import_only_lower_layers():
    problems = layering_violations(import_graph())
    assert not problems, "layering violations:\n" + "\n".join(problems)


def _model_part(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if parts[0] == "lapp_model" and len(parts) > 1 and parts[1] in MODEL_LEVELS else None


def model_layering_violations(graph: dict[str, dict[str, int]]) -> list[str]:
    problems = []
    for name, targets in sorted(graph.items()):
        part = _model_part(name)
        if part is None:
            continue
        for target, line in sorted(targets.items()):
            other = _model_part(target)
            if other is not None and other != part and MODEL_LEVELS[other] >= MODEL_LEVELS[part]:
                problems.append(f"{name} (line {line}) imports {target}: lapp_model.{part} (level "
                                f"{MODEL_LEVELS[part]}) may import only lower levels, not lapp_model.{other} "
                                f"(level {MODEL_LEVELS[other]})")
            if target.split(".")[:2] == ["lapp_model", "__init__"] or target == "lapp_model":
                problems.append(f"{name} (line {line}) imports the package face {target}: a part imports "
                                f"the module that holds a name, not the face")
    return problems


def test_lapp_model_parts_import_only_lower_levels():
    problems = model_layering_violations(import_graph())
    assert not problems, "lapp_model layering violations:\n" + "\n".join(problems)


def test_the_model_layering_check_sees_a_model_importing_training(tmp_path):
    graph = {"lapp_model.rgb.model": {"lapp_model.training.module": 3, "lapp_model.core.frame": 4}}
    problems = model_layering_violations(graph)
    assert len(problems) == 1 and "lapp_model.training.module" in problems[0]


def test_planning_uses_only_the_public_face_of_lapp_model():
    graph = import_graph()
    inside = [f"{name} (line {line}) imports {target}" for name, targets in sorted(graph.items())
              if name.split(".")[0] == "planning" for target, line in sorted(targets.items())
              if target.startswith("lapp_model.")]
    assert not inside, "planning reaches past lapp_model's face (lapp_model/__init__.py):\n" + "\n".join(inside)


def test_every_name_of_the_face_resolves():
    import lapp_model

    for name in lapp_model.__all__:
        assert getattr(lapp_model, name) is not None, name
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        lapp_model.nope  # noqa: B018
