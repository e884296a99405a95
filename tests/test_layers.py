"""The layout shows the architecture: a layer imports only the layers before it."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
# docs/architecture.md, in this order; constants, errors and files are shared by all.
LAYERS = ["testbed.model", "testbed.net", "agent", "testbed.emu", "testbed.report", "testbed.run", "testbed.commands"]
PURE = {"testbed.model", "testbed.net", "agent"}
IMPURE_MODULES = {"socket", "subprocess", "multiprocessing", "asyncio", "pyroute2"}


def _layer(module: str) -> int | None:
    for index, layer in enumerate(LAYERS):
        if module == layer or module.startswith(layer + "."):
            return index
    return None


def _imports(path: Path) -> list[str]:
    found = []
    for node in ast.walk(ast.parse(path.read_text())):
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


def test_the_check_notices_an_upward_import_and_an_impure_one(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("from testbed.run import stepper\nimport socket\nfrom testbed.model import world\n")
    assert _violations({"testbed.model.probe": probe}) == [
        "testbed.model.probe imports testbed.run",
        "testbed.model.probe imports testbed.run.stepper",
        "testbed.model.probe (pure) imports socket",
    ]
    assert _violations({"testbed.run.probe": probe}) == []
