"""A service never imports another service's internals, and ``services/common`` no service
(docs/ARCHITECTURE.md, "Packages"). Every ``import`` and ``from`` statement counts, including
those inside functions."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

FORBIDDEN: dict[str, tuple[str, ...]] = {
    "services/learner": ("services.simulator", "services.evaluator"),
    "services/evaluator": ("services.simulator", "services.learner"),
    "services/common": ("services.simulator", "services.learner", "services.evaluator"),
}
"""Package directory -> modules its files must not import."""

SANCTIONED = {("services/evaluator", "services.learner.policy")}
"""The evaluator rebuilds frozen policies with the learner's policy module; that crossing is
known and on its way out, and is the only one allowed."""


def imported(root: Path, path: Path) -> list[tuple[int, str]]:
    """(line, module) of every import in ``path``, relative ones resolved to absolute names."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = ".".join(path.relative_to(root).with_suffix("").parts[:-1])
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join([*base, node.module] if node.module else base)
            else:
                module = node.module or ""
            # ``from services import simulator`` imports the package itself
            out += [(node.lineno, f"{module}.{alias.name}") for alias in node.names]
    return out


def crosses(module: str, forbidden: str) -> bool:
    return module == forbidden or module.startswith(forbidden + ".")


def crossings(package: str, root: Path = ROOT) -> list[str]:
    found = []
    for path in sorted((root / package).rglob("*.py")):
        for line, module in imported(root, path):
            for forbidden in FORBIDDEN[package]:
                sanctioned = any(
                    crosses(module, allowed) for pkg, allowed in SANCTIONED if pkg == package
                )
                if crosses(module, forbidden) and not sanctioned:
                    found.append(f"{path.relative_to(root)}:{line} imports {module}")
    return found


@pytest.mark.parametrize("package", list(FORBIDDEN))
def test_no_package_imports_another_services_internals(package: str) -> None:
    assert crossings(package) == []


def test_the_check_sees_every_form_of_import(tmp_path: Path) -> None:
    source = (
        "import services.simulator.world\n"
        "from services.simulator import settings\n"
        "from services import simulator\n"
        "from ..simulator.tracks import load_track\n"
        "def late():\n"
        "    from services.simulator.settings import resolve\n"
        "from services.common.schedule import plain\n"
    )
    (tmp_path / "services" / "learner").mkdir(parents=True)
    (tmp_path / "services" / "learner" / "probe.py").write_text(source, encoding="utf-8")
    found = crossings("services/learner", tmp_path)
    lines = sorted(int(f.split(":")[1].split()[0]) for f in found)
    assert lines == [1, 2, 3, 4, 6]
