"""Which package may import which (docs/ARCHITECTURE.md, "Packages"), checked on the source.

Every ``import`` and ``from`` statement counts, at module level or inside a function, relative ones
resolved, and so does ``importlib.import_module`` with a literal name.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

SERVICE_RULES: dict[str, tuple[str, ...]] = {
    "services/learner": ("services.evaluator", "services.simulator"),
    "services/evaluator": ("services.learner", "services.simulator"),
    "services/simulator": ("services.learner", "services.evaluator"),
    "services/policy": ("services.learner", "services.evaluator", "services.simulator"),
    "services/common": ("services.learner", "services.evaluator", "services.simulator"),
    "services": ("trackshift",),
}
"""Directory -> modules no file under it may import: no service another service's package (what
they share lives in ``services/policy`` or ``services/common``), neither of those a service, and
nothing under ``services/`` the CLI."""


def imported_modules(path: Path, root: Path) -> Iterator[tuple[int, str]]:
    """(line, absolute module name) of every import in ``path``.

    ``from a.b import c`` yields ``a.b.c``: ``c`` may be a module (``from services import learner``)
    and a name inside ``a.b`` still starts with ``a.b``.
    """
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    parts = path.relative_to(root).with_suffix("").parts
    package = list(parts[:-1])  # a module's package and an ``__init__``'s own are its directory
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield node.lineno, alias.name
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package[: len(package) - node.level + 1]
                base = ".".join([*anchor, *([node.module] if node.module else [])])
            for alias in node.names:
                yield node.lineno, f"{base}.{alias.name}"
        elif (
            isinstance(node, ast.Call)
            and _called_name(node.func) == "import_module"
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
        ):
            yield node.lineno, node.args[0].value


def _called_name(func: ast.expr) -> str | None:
    if isinstance(func, ast.Name):
        return func.id
    if isinstance(func, ast.Attribute):
        return func.attr
    return None


def _is_within(module: str, forbidden: str) -> bool:
    return module == forbidden or module.startswith(forbidden + ".")


def forbidden_imports(rules: dict[str, tuple[str, ...]], root: Path = ROOT) -> list[str]:
    """``path:line imports module`` for every import that breaks one of ``rules``."""
    found = []
    for directory, forbidden in rules.items():
        for path in sorted((root / directory).rglob("*.py")):
            for line, module in imported_modules(path, root):
                if any(_is_within(module, f) for f in forbidden):
                    found.append(f"{path.relative_to(root)}:{line} imports {module}")
    return found


def test_services_import_neither_each_other_nor_the_cli() -> None:
    assert forbidden_imports(SERVICE_RULES) == []


@pytest.mark.parametrize(
    ("source", "caught"),
    [
        ("import services.learner.dqn\n", True),
        ("from services.learner import dqn\n", True),
        ("from services import learner\n", True),
        ("from ..learner.replay import Batch\n", True),
        ("from .. import learner\n", True),
        ("def late():\n    from services.learner.dqn import DQNAgent\n", True),
        ("import importlib\nimportlib.import_module('services.learner.node')\n", True),
        ("import trackshift.cli\n", True),
        ("from services.policy.greedy import GreedyPolicy\n", False),
        ("from services.learnerish import x\n", False),
        ("from . import metrics\n", False),
    ],
)
def test_every_form_of_import_is_seen(tmp_path: Path, source: str, caught: bool) -> None:
    probe = tmp_path / "services" / "evaluator" / "probe.py"
    probe.parent.mkdir(parents=True)
    probe.write_text(source, encoding="utf-8")
    found = forbidden_imports({"services/evaluator": ("services.learner", "trackshift")}, tmp_path)
    assert bool(found) is caught, found


PACKAGES = ("protocol", "services", "trackshift")


def _module_of(path: Path, root: Path) -> str:
    parts = path.relative_to(root).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _runtime_imports(path: Path, root: Path) -> Iterator[tuple[int, str]]:
    """The imports of ``path`` that run (those under ``if TYPE_CHECKING:`` only type)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    typing_only = {
        id(inner)
        for node in ast.walk(tree)
        if isinstance(node, ast.If)
        and ast.unparse(node.test) in ("TYPE_CHECKING", "typing.TYPE_CHECKING")
        for stmt in node.body
        for inner in ast.walk(stmt)
    }
    lines = {n.lineno for n in ast.walk(tree) if id(n) in typing_only and hasattr(n, "lineno")}
    for line, module in imported_modules(path, root):
        if line not in lines:
            yield line, module


def import_graph(root: Path = ROOT) -> dict[str, set[str]]:
    """Module -> the project modules it imports (at module level or in a function)."""
    files = [p for pkg in PACKAGES for p in sorted((root / pkg).rglob("*.py"))]
    modules = {_module_of(p, root) for p in files}
    graph: dict[str, set[str]] = {}
    for path in files:
        edges = graph.setdefault(_module_of(path, root), set())
        for _line, name in _runtime_imports(path, root):
            # ``from a.b import c`` names the module a.b.c, or a name in the module a.b.
            target = name if name in modules else name.rpartition(".")[0]
            if target in modules and target != _module_of(path, root):
                edges.add(target)
    return graph


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                groups.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return groups


def test_no_import_cycle_in_the_tree() -> None:
    assert import_cycles(import_graph()) == []


def test_a_cycle_through_a_late_import_is_found(tmp_path: Path) -> None:
    pkg = tmp_path / "services" / "learner"
    pkg.mkdir(parents=True)
    (pkg / "a.py").write_text("def f():\n    from services.learner.b import g\n")
    (pkg / "b.py").write_text("from services.learner import a\n")
    (pkg / "c.py").write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                              "    from services.learner.a import f\n")  # fmt: skip
    (tmp_path / "protocol").mkdir()
    (tmp_path / "trackshift").mkdir()
    assert import_cycles(import_graph(tmp_path)) == [["services.learner.a", "services.learner.b"]]
