"""The three floors stay honest: contract (of2) ← services ← tools (of2tools).

import-linter checks the contracts written in pyproject.toml ([tool.importlinter]): the
layers, "no service imports another", and pure laws and metrics. Its graph includes
imports inside functions, so an upward import cannot hide in one. The diagram in
docs/architecture.md is generated from the same graph and must match it.
"""

from __future__ import annotations

import ast
import runpy
from pathlib import Path

import grimp
import pytest
from importlinter.cli import lint_imports

from .lint_contracts import PrivateImportContract, private_imports

ROOT = Path(__file__).resolve().parents[1]
PROJECT = ("of2", "services", "of2tools")


def test_import_contracts_hold():
    assert lint_imports(config_filename=str(ROOT / "pyproject.toml"), no_cache=True, no_logo=True) == 0


def test_the_contracts_name_every_service():
    """A new service package must join the independence contract (else it could import another)."""
    import tomllib

    contracts = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["importlinter"]["contracts"]
    independent = next(c for c in contracts if c["type"] == "independence")["modules"]
    packages = sorted(f"services.{p.name}" for p in (ROOT / "services").iterdir()
                      if p.is_dir() and (p / "__init__.py").exists())
    assert sorted(independent) == packages


def _function_local_project_imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text())
    found = []
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for node in ast.walk(fn):
                if isinstance(node, ast.ImportFrom) and (node.level > 0 or (node.module or "").split(".")[0] in PROJECT):
                    found.append(f"{path.relative_to(ROOT)}:{node.lineno}")
                elif isinstance(node, ast.Import) and any(a.name.split(".")[0] in PROJECT for a in node.names):
                    found.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    return found


@pytest.mark.parametrize("package", ["of2", "services"])
def test_no_project_import_hides_in_a_function(package):
    """The contract and the services import their own floor and below at the top of each module."""
    offenders = [hit for f in sorted((ROOT / package).rglob("*.py")) for hit in _function_local_project_imports(f)]
    assert offenders == [], f"function-local project imports: {offenders}"


def test_no_private_name_or_module_is_imported_across_modules():
    """A leading underscore means "this module's own": another module (a test included) that
    needs it is using an unwritten contract. Make the name public or go through one that is.
    (import-linter checks the packages through tests/lint_contracts.py; this adds the tests
    and scripts, which are not among its root packages.)"""
    offenders = [hit for pkg in (*PROJECT, "tests", "scripts") for f in sorted((ROOT / pkg).rglob("*.py"))
                 for hit in private_imports(f.read_text(), str(f.relative_to(ROOT)))]
    assert offenders == [], f"imports of private names or modules: {offenders}"


def test_the_private_import_check_sees_each_form():
    sources = ["from services.sim.service import state_message, _hidden", "from ._common import as_vec",
               "from services.controller.laws import _common", "import services._private.mod"]
    for src in sources:
        assert private_imports(src, "x.py") == ["x.py:1"], src
    assert private_imports("from __future__ import annotations\nfrom of2 import wire", "x.py") == []


def test_the_private_import_contract_breaks_on_a_private_import(tmp_path, monkeypatch):
    """The import-linter contract type itself (tests/lint_contracts.py) on a package of two
    modules, one importing the other's private name: broken, naming the importer and line."""
    pkg = tmp_path / "privpkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("_hidden = 1\npublic = 2\n")
    (pkg / "b.py").write_text("from privpkg.a import public\n")
    (pkg / "c.py").write_text("import os\nfrom privpkg.a import _hidden\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    graph = grimp.build_graph("privpkg", cache_dir=None)
    contract = PrivateImportContract(name="t", session_options={}, contract_options={"packages": ["privpkg"]})
    check = contract.check(graph, verbose=False)
    assert not check.kept and check.metadata["offenders"] == ["privpkg.c:2"]


def unexplained_local_imports(source: str, where: str) -> list[str]:
    """Every import inside a function with no reason beside it: a comment on its line, or
    on a line of the block of imports it belongs to, or on the line just above that block."""
    lines = source.splitlines()
    found = []
    for fn in ast.walk(ast.parse(source)):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if isinstance(node, (ast.Import, ast.ImportFrom)):
                k = node.lineno - 1
                block = [lines[k]]
                while k > 0 and lines[k - 1].strip().startswith(("from ", "import ", "#")):
                    k -= 1
                    block.append(lines[k])
                if not any("#" in line for line in block):
                    found.append(f"{where}:{node.lineno}")
    return found


def test_every_function_local_import_says_why():
    """A function-local import is deferred for a reason (start-up time, an optional or heavy
    dependency, a process that must not load something): it says which, in one line."""
    offenders = [hit for pkg in PROJECT for f in sorted((ROOT / pkg).rglob("*.py"))
                 for hit in unexplained_local_imports(f.read_text(), str(f.relative_to(ROOT)))]
    assert offenders == [], f"function-local imports without a reason: {offenders}"


def test_the_local_import_check_sees_a_bare_one():
    assert unexplained_local_imports("def f():\n    import ray\n", "x.py") == ["x.py:2"]
    assert unexplained_local_imports("def f():\n    import ray  # heavy\n", "x.py") == []
    assert unexplained_local_imports("def f():\n    # heavy\n    import ray\n    import zenoh\n", "x.py") == []


def test_architecture_diagram_is_generated_from_the_code():
    graph = runpy.run_path(str(ROOT / "scripts" / "architecture_graph.py"))
    doc = (ROOT / "docs" / "architecture.md").read_text()
    assert graph["block"]() in doc, "docs/architecture.md is stale: run `python scripts/architecture_graph.py --write`"


def test_a_layer_violation_is_caught(tmp_path, monkeypatch):
    """The check can fail: a contract module that imports a service breaks the layers contract."""
    import shutil

    for pkg in PROJECT:
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "pyproject.toml")
    (tmp_path / "of2" / "wire.py").write_text((ROOT / "of2" / "wire.py").read_text()
                                              + "\n\ndef _bad():\n    import services.sim.model  # noqa\n")
    monkeypatch.chdir(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    for mod in [m for m in list(__import__("sys").modules) if m.split(".")[0] in PROJECT]:
        monkeypatch.delitem(__import__("sys").modules, mod)
    assert lint_imports(config_filename=str(tmp_path / "pyproject.toml"), no_cache=True, no_logo=True) != 0
