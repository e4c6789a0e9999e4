"""The package's shape: imports run one way, from the shapes at the bottom to the command line on top.

Every import in ``isojax/`` (module level, inside functions and under ``TYPE_CHECKING`` alike) is read with `ast`,
resolved to the isojax module it names, and checked: no cycle anywhere, no module of a method (geometry, stages,
soft, paper, tracked) importing the evaluation, the two methods independent of each other, and no arrow pointing to a
higher layer than its own.
"""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx
import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "isojax"

#: Layers from the bottom up; a module may import its own layer and those below. The longest matching prefix wins.
LAYERS = [
    ("core", ("isojax.errors", "isojax.config", "isojax._files", "isojax._timing", "isojax._threads", "isojax._kernels",
              "isojax.result")),
    ("geometry", ("isojax.geometry",)),
    ("stages", ("isojax.stages",)),
    ("soft", ("isojax.soft",)),
    ("methods", ("isojax.paper", "isojax.tracked")),
    ("scoring", ("isojax.eval.groundtruth", "isojax.eval.metrics", "isojax.eval.scoring", "isojax.eval.datasets",
                 "isojax.eval.protocol", "isojax.eval.peers", "isojax.eval")),
    ("drivers", ("isojax.pipeline", "isojax.many", "isojax._many_worker")),
    ("evaluation", ("isojax.eval.records", "isojax.eval.reports", "isojax.eval.distributed",
                    "isojax.eval.evaluation")),
    ("user", ("isojax.cli", "isojax.demo", "isojax.viz", "isojax.__main__")),
]
METHOD_PACKAGES = ("isojax.geometry", "isojax.stages", "isojax.soft", "isojax.paper", "isojax.tracked")


def module_name(path: Path, root: Path) -> str:
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def import_graph(root: Path = PACKAGE) -> nx.DiGraph:
    """``module -> imported module`` for every isojax import under ``root`` (the package's ``__init__``, which
    re-exports the public names lazily, is left out: it stands above everything)."""
    files = {module_name(p, root): p for p in root.rglob("*.py")}
    modules = set(files)
    g = nx.DiGraph()
    for name, path in files.items():
        if name == root.name:
            continue
        g.add_node(name)
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                if node.level:
                    base = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(base + ([node.module] if node.module else []))
                else:
                    base = node.module or ""
                # "from pkg import name": the submodule pkg.name if there is one, else pkg itself.
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in modules else base for a in node.names]
            for t in targets:
                while t and t not in modules:  # "import isojax.stages.batch" of a name inside a module
                    t = t.rpartition(".")[0]
                if t and t != name and t != root.name:
                    g.add_edge(name, t)
    return g


def layer(module: str) -> int:
    found = [(len(p), i) for i, (_, prefixes) in enumerate(LAYERS) for p in prefixes
             if module == p or module.startswith(p + ".")]
    assert found, f"{module} is in no layer of tests/test_structure.py; place it"
    return max(found)[1]


@pytest.fixture(scope="module")
def graph():
    return import_graph()


def test_the_graph_sees_the_imports(graph):
    # A sanity check of the reader itself: known arrows, relative and lazy ones included.
    assert graph.has_edge("isojax.pipeline", "isojax.tracked.method")
    assert graph.has_edge("isojax.paper.engine", "isojax.paper.method")  # from . import method
    assert graph.has_edge("isojax.paper.method", "isojax.soft")  # a lazy import inside a function
    assert len(graph) > 40


def test_no_import_cycle(graph):
    cycles = list(nx.simple_cycles(graph))
    assert not cycles, f"import cycles: {cycles[:5]}"


def test_the_methods_never_import_the_evaluation(graph):
    bad = [(a, b) for a, b in graph.edges if a.startswith(METHOD_PACKAGES) and b.startswith("isojax.eval")]
    assert not bad, bad


def test_the_two_methods_are_independent(graph):
    bad = [(a, b) for a, b in graph.edges
           if (a.startswith("isojax.paper") and b.startswith("isojax.tracked"))
           or (a.startswith("isojax.tracked") and b.startswith("isojax.paper"))]
    assert not bad, bad


def test_every_import_points_down(graph):
    up = [(a, LAYERS[layer(a)][0], b, LAYERS[layer(b)][0]) for a, b in graph.edges if layer(b) > layer(a)]
    assert not up, up
