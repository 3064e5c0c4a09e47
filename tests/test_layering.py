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
