"""Import rules of the whole tree, checked on the source with ``ast`` (no module is imported).

* Layers: ``tm_core`` imports nothing from ``usd_export`` or ``service``, ``usd_export`` nothing
  from ``service``, and no shipped package imports the build tools and benchmarks (``scripts``,
  ``benchmarks``).
* ``tm_core`` stands on the standard library (without its network, process and GUI modules),
  NumPy and SciPy only: no web, schema, USD, plotting or other I/O library.
* Private names stay home: a name with one leading underscore (dunders excluded) is used only by
  the module that defines it, and a private module ``pkg._mod`` only inside ``pkg``. Checked for
  ``from X import _name``, ``import X._mod`` and attribute access ``X._name`` through a name bound
  to a module of the tree.

Each test lists every violation as ``path:line: what``.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from functools import cache
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
#: The top-level packages of the tree that the rules cover.
PACKAGES = ("tm_core", "usd_export", "service", "scripts", "benchmarks")
#: Packages that are installed; the rest (build tools, benchmarks) is not shipped.
SHIPPED = ("tm_core", "usd_export", "service")
#: What each shipped package must not import (its layers above and the unshipped tools).
FORBIDDEN = {
    "tm_core": ("usd_export", "service", "scripts", "benchmarks"),
    "usd_export": ("service", "scripts", "benchmarks"),
    "service": ("scripts", "benchmarks"),
}
#: Third-party packages tm_core may import.
CORE_THIRD_PARTY = ("numpy", "scipy")
#: Standard-library modules tm_core must not import (network, web, processes, GUI, databases).
CORE_STDLIB_DENIED = (
    "asyncio", "dbm", "email", "ftplib", "http", "imaplib", "multiprocessing", "poplib",
    "shelve", "smtplib", "socket", "socketserver", "sqlite3", "ssl", "subprocess", "telnetlib",
    "tkinter", "urllib", "webbrowser", "wsgiref", "xmlrpc",
)


@dataclass(frozen=True)
class Source:
    """One Python file of the tree: its path, dotted module name and syntax tree."""

    path: Path
    module: str
    is_package: bool
    tree: ast.Module

    @property
    def package(self) -> str:
        """The package a relative import starts from."""
        return self.module if self.is_package else self.module.rpartition(".")[0]

    def where(self, node: ast.AST) -> str:
        return f"{self.path.relative_to(ROOT)}:{getattr(node, 'lineno', 0)}"


@cache
def sources() -> tuple[Source, ...]:
    out = []
    for top in PACKAGES:
        for path in sorted((ROOT / top).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            is_package = parts[-1] == "__init__"
            if is_package:
                parts.pop()
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
            out.append(Source(path, ".".join(parts), is_package, tree))
    return tuple(out)


@cache
def modules() -> frozenset[str]:
    """Dotted names of every module and package of the tree (namespace packages included)."""
    names = set()
    for src in sources():
        parts = src.module.split(".")
        names.update(".".join(parts[: k + 1]) for k in range(len(parts)))
    return frozenset(names)


def is_private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def absolute(src: Source, node: ast.ImportFrom) -> str:
    """The absolute module name of a ``from ... import`` (relative imports resolved)."""
    if node.level == 0:
        return node.module or ""
    base = src.package.split(".")
    base = base[: len(base) - (node.level - 1)]
    return ".".join(base + ([node.module] if node.module else []))


def imported_modules(src: Source) -> Iterator[tuple[ast.AST, str]]:
    """(node, absolute module) of every import in ``src``, at any depth (lazy imports too).

    ``from a import b`` yields ``a``, and also ``a.b`` when that is a module of the tree;
    ``importlib.import_module("a.b")`` with a constant name counts as an import.
    """
    for node in ast.walk(src.tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node, alias.name
        elif isinstance(node, ast.ImportFrom):
            mod = absolute(src, node)
            yield node, mod
            for alias in node.names:
                if f"{mod}.{alias.name}" in modules():
                    yield node, f"{mod}.{alias.name}"
        elif (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Attribute | ast.Name)
            and (node.func.attr if isinstance(node.func, ast.Attribute) else node.func.id)
            in ("import_module", "__import__")
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            yield node, node.args[0].value


def private_module_violation(user: Source, module: str) -> str | None:
    """Why ``user`` may not import ``module`` (a private module outside its package), or None."""
    parts = module.split(".")
    for k, part in enumerate(parts):
        if is_private(part):
            home = ".".join(parts[:k])  # the package the private module belongs to
            if not (user.module == home or user.module.startswith(home + ".")):
                return f"private module {'.'.join(parts[: k + 1])} used outside {home}"
    return None


def private_name_violation(user: Source, module: str, name: str) -> str | None:
    """Why ``user`` may not use ``module.name``, or None (a submodule follows the module rule)."""
    if f"{module}.{name}" in modules():
        return private_module_violation(user, f"{module}.{name}")
    if is_private(name) and module != user.module:
        return f"private name {module}.{name}"
    return None


def module_bindings(src: Source) -> dict[str, str]:
    """Local names that import statements bind to modules of the tree: name -> dotted module."""
    bound: dict[str, str] = {}
    for node in ast.walk(src.tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.asname:
                    bound[alias.asname] = alias.name
                else:
                    top = alias.name.split(".")[0]
                    bound[top] = top
        elif isinstance(node, ast.ImportFrom):
            mod = absolute(src, node)
            for alias in node.names:
                if f"{mod}.{alias.name}" in modules():
                    bound[alias.asname or alias.name] = f"{mod}.{alias.name}"
    return {k: v for k, v in bound.items() if v.split(".")[0] in PACKAGES}


def attribute_chain(node: ast.Attribute) -> tuple[str, list[str]] | None:
    """``a.b.c`` -> ("a", ["b", "c"]); None when the chain does not start at a name."""
    attrs = []
    cur: ast.expr = node
    while isinstance(cur, ast.Attribute):
        attrs.append(cur.attr)
        cur = cur.value
    if not isinstance(cur, ast.Name):
        return None
    return cur.id, attrs[::-1]


def private_uses(src: Source) -> Iterator[str]:
    """Every use of another module's private name or package's private module in ``src``."""
    for node in ast.walk(src.tree):
        reasons: list[str | None] = []
        if isinstance(node, ast.Import):
            reasons = [private_module_violation(src, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            mod = absolute(src, node)
            if mod.split(".")[0] in PACKAGES:
                reasons = [private_module_violation(src, mod)]
                reasons += [private_name_violation(src, mod, a.name) for a in node.names]
        for reason in reasons:
            if reason:
                yield f"{src.where(node)}: {reason}"
    bound = module_bindings(src)
    seen = set()
    for node in ast.walk(src.tree):
        if not isinstance(node, ast.Attribute):
            continue
        chain = attribute_chain(node)
        if chain is None or chain[0] not in bound:
            continue
        module = bound[chain[0]]
        for attr in chain[1]:
            reason = private_name_violation(src, module, attr)
            if reason and (node.lineno, reason) not in seen:
                seen.add((node.lineno, reason))
                yield f"{src.where(node)}: {reason}"
            if f"{module}.{attr}" not in modules():
                break
            module = f"{module}.{attr}"


def test_the_rules_see_the_tree():
    names = modules()
    assert {"tm_core.api", "tm_core.kernels.ggx", "usd_export", "service", "scripts"} <= names
    assert len(sources()) > 50


def test_layers():
    bad = []
    for src in sources():
        top = src.module.split(".")[0]
        for node, mod in imported_modules(src):
            if mod.split(".")[0] in FORBIDDEN.get(top, ()):
                bad.append(f"{src.where(node)}: {top} imports {mod}")
    assert not bad, "\n".join(bad)


def test_tm_core_imports_only_the_standard_library_numpy_and_scipy():
    allowed = set(sys.stdlib_module_names) - set(CORE_STDLIB_DENIED)
    allowed |= {"tm_core", *CORE_THIRD_PARTY}
    bad = [
        f"{src.where(node)}: tm_core imports {mod}"
        for src in sources()
        if src.module.split(".")[0] == "tm_core"
        for node, mod in imported_modules(src)
        if mod.split(".")[0] not in allowed
    ]
    assert not bad, "\n".join(bad)


def test_no_private_names_across_modules():
    bad = [line for src in sources() for line in private_uses(src)]
    assert not bad, f"{len(bad)} uses of private names:\n" + "\n".join(bad)


def test_the_checker_catches_what_it_should():
    code = (
        "import tm_core.models.tm6 as t6\n"
        "from tm_core.models.tm6 import _ratio, stack_to_lobes\n"
        "from tm_core import api\n"
        "x = t6._ratio\n"
        "y = api.MODELS\n"
        "z = api._cos\n"
        "from service.commands import _common\n"
    )
    fake = Source(ROOT / "usd_export" / "fake.py", "usd_export.fake", False, ast.parse(code))
    found = [line.split(": ", 1)[1] for line in private_uses(fake)]
    assert sorted(found) == sorted([
        "private name tm_core.models.tm6._ratio",
        "private name tm_core.models.tm6._ratio",
        "private name tm_core.api._cos",
        "private module service.commands._common used outside service.commands",
    ])
    inside = Source(ROOT / "service" / "commands" / "x.py", "service.commands.x", False,
                    ast.parse("from service.commands import _common\nfrom . import _common\n"))
    assert list(private_uses(inside)) == []


def _printed_by(code: str) -> str:
    """What ``code`` prints when run in a new Python process (its modules loaded from scratch)."""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return out.stdout.strip()


def test_tm_core_imports_no_io_frameworks():
    assert _printed_by(
        "import sys, tm_core, tm_core.api, tm_core.stack;"
        "bad = [m for m in ('pydantic', 'pxr', 'MaterialX', 'fastapi', 'uvicorn', 'matplotlib')"
        " if m in sys.modules];"
        "print(','.join(bad))") == ""


def test_a_default_call_does_not_import_scipy_optimize():
    """scipy.optimize takes ~0.4 s to import (most of a one-shot CLI call's start-up): only the
    off-by-default fit of tmx's lobes (Features(fit=True)) needs it, and imports it there. A
    first tmx call in a new process must not load it."""
    assert _printed_by(
        "import sys, numpy as np, tm_core;"
        "from tm_core.stack import Stack, Dielectric, Medium, Conductor;"
        "s = Stack((Dielectric(1.5, 0.1), Medium(1.0, 1.0, 0.0, 0.5), Conductor(0.2, 3.0, 0.2)));"
        "tm_core.lobes(s, np.array([0.5]));"
        "print('scipy.optimize' in sys.modules)") == "False"
