"""The layout shows the architecture: a layer imports only the layers before it (so the
agent depends on the scenario model alone), and no modules import each other in a circle,
lazily or not."""

from __future__ import annotations

import ast
from pathlib import Path

import networkx as nx

REPO = Path(__file__).resolve().parent.parent
# docs/architecture.md, in this order; constants, errors and files are shared by all.
LAYERS = ["testbed.model", "agent", "testbed.net", "testbed.emu", "testbed.report", "testbed.run", "testbed.commands"]
PURE = {"testbed.model", "testbed.net", "agent"}
IMPURE_MODULES = {"socket", "subprocess", "multiprocessing", "asyncio", "pyroute2"}


def _layer(module: str) -> int | None:
    for index, layer in enumerate(LAYERS):
        if module == layer or module.startswith(layer + "."):
            return index
    return None


def _imports(path: Path, typing_only: bool = True) -> list[str]:
    """Every module ``path`` imports, function-level ones included; ``typing_only=False``
    leaves out those under ``if TYPE_CHECKING:``, which never run."""
    tree = ast.parse(path.read_text())
    if not typing_only:
        for node in ast.walk(tree):
            if isinstance(node, ast.If) and isinstance(node.test, ast.Name) and node.test.id == "TYPE_CHECKING":
                node.body = []
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found += [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.append(node.module)
            found += [f"{node.module}.{alias.name}" for alias in node.names]
    return found


def _violations(modules: dict[str, Path]) -> list[str]:
    bad = []
    for module, path in modules.items():
        mine = _layer(module)
        if mine is None:
            continue
        for imported in _imports(path):
            theirs = _layer(imported)
            if theirs is not None and theirs > mine:
                bad.append(f"{module} imports {imported}")
            if LAYERS[mine] in PURE and imported.split(".")[0] in IMPURE_MODULES:
                bad.append(f"{module} (pure) imports {imported}")
    return bad


def _sources() -> dict[str, Path]:
    paths = sorted(p for d in ("testbed", "agent") for p in (REPO / d).rglob("*.py"))
    return {".".join(p.relative_to(REPO).with_suffix("").parts): p for p in paths}


def test_every_layer_imports_only_the_layers_before_it():
    assert _violations(_sources()) == []


def _cycles(modules: dict[str, Path]) -> list[list[str]]:
    graph = nx.DiGraph()
    for module, path in modules.items():
        graph.add_node(module)
        for imported in _imports(path, typing_only=False):  # lazy ones included
            if imported in modules and imported != module:
                graph.add_edge(module, imported)
    return [sorted(c) for c in nx.strongly_connected_components(graph) if len(c) > 1]


def test_no_modules_import_each_other_in_a_circle():
    assert _cycles(_sources()) == []


def test_the_cycle_check_notices_a_lazy_circle(tmp_path):
    a, b = tmp_path / "a.py", tmp_path / "b.py"
    a.write_text("import testbed.x.b\n")
    b.write_text("def f():\n    from testbed.x import a\n")
    assert _cycles({"testbed.x.a": a, "testbed.x.b": b}) == [["testbed.x.a", "testbed.x.b"]]


def test_the_check_notices_an_upward_import_and_an_impure_one(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("from testbed.run import stepper\nimport socket\nfrom testbed.model import world\n")
    assert _violations({"testbed.model.probe": probe}) == [
        "testbed.model.probe imports testbed.run",
        "testbed.model.probe imports testbed.run.stepper",
        "testbed.model.probe (pure) imports socket",
    ]
    assert _violations({"testbed.run.probe": probe}) == []
