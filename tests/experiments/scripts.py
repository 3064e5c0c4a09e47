"""Loading the study scripts of ``experiments/`` (not a package) as modules."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

EXPERIMENTS = Path(__file__).resolve().parents[2] / "experiments"


def load_script(study: str, name: str) -> ModuleType:
    """``experiments/<study>/<name>.py`` as the module ``<study>_<name>`` (its folder on the path
    while it loads, for the imports of the files beside it)."""
    here = EXPERIMENTS / study
    sys.path.insert(0, str(here))
    try:
        module_name = f"{study.replace('-', '_')}_{name}"
        spec = importlib.util.spec_from_file_location(module_name, here / f"{name}.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = module
        spec.loader.exec_module(module)
        return module
    finally:
        sys.path.remove(str(here))
