"""An import-linter contract type of the project's own: no module imports another module's
private names (``from x import _y``) or private modules (``x._y``).

pyproject.toml registers it (``[tool.importlinter] contract_types``), so ``lint-imports`` run
from the repository's root checks it beside the layers, and tests/test_layering.py runs the
same contracts. A leading underscore means "this module's own": a module that needs it is
using an unwritten contract; make the name public or go through one that is.
"""

from __future__ import annotations

import ast
import importlib.util
from pathlib import Path

from grimp import ImportGraph
from importlinter.application import output
from importlinter.domain import fields
from importlinter.domain.contract import Contract, ContractCheck


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def private_imports(source: str, where: str) -> list[str]:
    """Every import in ``source`` of a private name (``from x import _y``) or of a private
    module (any ``_part`` of its dotted path, relative or absolute), as ``where:line``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom):
            if any(_private(p) for p in (node.module or "").split(".")) or any(_private(a.name) for a in node.names):
                found.append(f"{where}:{node.lineno}")
        elif isinstance(node, ast.Import) and any(_private(p) for a in node.names for p in a.name.split(".")):
            found.append(f"{where}:{node.lineno}")
    return found


class PrivateImportContract(Contract):
    """No module of ``packages`` imports a private name or module (options: ``packages``, the
    top-level packages whose files are read; the graph's modules of them are checked)."""

    type_name = "no private imports"
    packages = fields.ListField(subfield=fields.StringField())

    def check(self, graph: ImportGraph, verbose: bool) -> ContractCheck:
        wanted = {str(p) for p in self.packages}  # type: ignore[attr-defined]
        offenders: list[str] = []
        for module in sorted(m for m in graph.modules if m.split(".")[0] in wanted):
            spec = importlib.util.find_spec(module)
            if spec is None or not spec.origin or not spec.origin.endswith(".py"):
                continue
            path = Path(spec.origin)
            offenders += private_imports(path.read_text(encoding="utf-8"), module)
        return ContractCheck(kept=not offenders, metadata={"offenders": offenders})

    def render_broken_contract(self, check: ContractCheck) -> None:
        for hit in check.metadata["offenders"]:
            output.print_error(f"{hit} imports a private name or module")
            output.new_line()
