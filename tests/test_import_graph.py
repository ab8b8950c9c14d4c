"""The import graph of the code: no circles in `twin/` or in the macro-language, one direction between layers.

The graph is read from the sources with `ast`, not by importing them: every `import`
and `from ... import` counts wherever it stands (module level, under `if TYPE_CHECKING`,
inside a function), so a circle cannot be hidden by deferring one of its imports.
`from pkg import name` counts as an import of `pkg` (Python runs its `__init__`) and
of the submodule `pkg.name` when there is one. The graph builder is checked first on a
small tree of its own.
"""

from __future__ import annotations

import ast
from collections.abc import Iterable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules(root: Path, packages: Iterable[str]) -> dict[str, Path]:
    return {_module_name(root, p): p for pkg in packages for p in sorted((root / pkg).rglob("*.py"))}


def _imported(node: ast.Import | ast.ImportFrom, module: str, is_package: bool) -> list[str]:
    """Every dotted name an import statement may load: the module, and `module.name` for each name."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if node.level:
        base = module.split(".") if is_package else module.split(".")[:-1]
        base = base[: len(base) - (node.level - 1)]
        target = ".".join([*base, *([node.module] if node.module else [])])
    else:
        target = node.module or ""
    return [target, *(f"{target}.{a.name}" for a in node.names)]


def import_graph(root: Path, packages: Iterable[str]) -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    """(edges between the modules under `root/<package>`, every top-level name each module imports)."""
    modules = _modules(root, packages)
    edges: dict[str, set[str]] = {}
    externals: dict[str, set[str]] = {}
    for name, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        targets: set[str] = set()
        tops: set[str] = set()
        for node in ast.walk(tree):
            if isinstance(node, ast.Import | ast.ImportFrom):
                for dotted in _imported(node, name, path.name == "__init__.py"):
                    tops.add(dotted.split(".")[0])
                    while dotted and dotted not in modules:
                        dotted = dotted.rpartition(".")[0]
                    if dotted and dotted != name:
                        targets.add(dotted)
        edges[name] = targets
        externals[name] = tops
    return edges, externals


def cycles(edges: dict[str, set[str]], within: str | None = None) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), restricted to `within.*`."""
    nodes = [n for n in edges if within is None or n == within or n.startswith(within + ".")]
    keep = set(nodes)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(edges[v] & keep):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for n in nodes:
        if n not in index:
            visit(n)
    return found


def _describe(found: list[list[str]], edges: dict[str, set[str]]) -> str:
    return "; ".join(", ".join(f"{a} -> {sorted(edges[a] & set(c))}" for a in c) for c in found)


def _write(root: Path, files: dict[str, str]) -> None:
    for rel, text in files.items():
        p = root / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(text)


def test_the_graph_builder_sees_every_kind_of_import(tmp_path: Path) -> None:
    _write(tmp_path, {
        "pkg/__init__.py": "",
        "pkg/a.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg.b import B\n",
        "pkg/b.py": "from pkg import a\n",
        "pkg/sub/__init__.py": "from .c import C\n",
        "pkg/sub/c.py": "def f():\n    from ..d import D\n",
        "pkg/d.py": "import pkg.sub.c as c\nimport zenoh\n",
        "pkg/e.py": "from pkg.sub import c\nimport pkg.d\n",
    })
    edges, externals = import_graph(tmp_path, ["pkg"])
    assert edges["pkg.a"] == {"pkg.b"} and edges["pkg.b"] == {"pkg", "pkg.a"}
    assert edges["pkg.sub"] == {"pkg.sub.c"} and edges["pkg.sub.c"] == {"pkg.d"}
    assert edges["pkg.d"] == {"pkg.sub.c"} and edges["pkg.e"] == {"pkg.sub", "pkg.sub.c", "pkg.d"}
    assert cycles(edges) == [["pkg.a", "pkg.b"], ["pkg.d", "pkg.sub.c"]]
    assert cycles(edges, within="pkg.sub") == []
    assert "zenoh" in externals["pkg.d"] and "zenoh" not in externals["pkg.e"]


@pytest.fixture(scope="module")
def graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    return import_graph(ROOT, ["twin", "plant_bridge"])


@pytest.mark.parametrize("package", ["twin", "plant_bridge.plans"])
def test_no_import_circle(graph, package: str) -> None:
    edges, _ = graph
    assert any(n.startswith(package + ".") for n in edges), f"no modules found under {package}"
    found = cycles(edges, within=package)
    assert found == [], f"import circles in {package}: {_describe(found, edges)}"


def test_twin_never_imports_the_service_or_zenoh(graph) -> None:
    _, externals = graph
    offenders = {m: sorted(t & {"plant_bridge", "zenoh"}) for m, t in externals.items()
                 if m.split(".")[0] == "twin" and t & {"plant_bridge", "zenoh"}}
    assert offenders == {}
