"""The two front ends stand on one operations layer: neither imports the other.

``service.commands`` (the CLI) and ``service.routes`` (the HTTP routes) may import
``service.operations``; ``service.operations`` imports neither front end. Checked on the source
with ``ast``, so an import inside a function counts too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SERVICE = Path(__file__).resolve().parents[2] / "service"

#: package -> the packages its modules must not import
RULES = {
    "commands": ("service.routes", "service.app"),
    "routes": ("service.commands", "service.cli"),
    "operations": ("service.commands", "service.cli", "service.routes", "service.app"),
}


def imported(path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in ``path``, absolute or relative to its package."""
    package = "service." + path.parent.name
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*parts, base] if base else parts)
            out.append((node.lineno, base))
            out += [(node.lineno, f"{base}.{alias.name}") for alias in node.names]
    return out


@pytest.mark.parametrize("package", sorted(RULES))
def test_front_ends_do_not_import_each_other(package: str) -> None:
    files = sorted((SERVICE / package).glob("*.py"))
    assert files, package
    bad = [
        f"{path.relative_to(SERVICE.parent)}:{line}: imports {module}"
        for path in files
        for line, module in imported(path)
        if any(module == f or module.startswith(f + ".") for f in RULES[package])
    ]
    assert not bad, "\n".join(bad)


def test_the_checker_sees_a_forbidden_import(tmp_path: Path) -> None:
    routes = tmp_path / "routes"
    routes.mkdir()
    (routes / "x.py").write_text(
        "def f():\n    from service.commands.lobes import run\n"
        "from ..commands import _common\n"
    )
    modules = [m for _, m in imported(routes / "x.py")]
    assert "service.commands.lobes" in modules and "service.commands._common" in modules
