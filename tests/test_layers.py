"""The package's folders are its layers: every module imports, and no layer imports one
above it (sim knows nothing of configs, files or the command line; store nothing of
studies or reports). Inside study, config and analysis import no command, and analysis
no run directory."""

import ast
import importlib
from pathlib import Path

import pytest

pytestmark = pytest.mark.quick  # the whole file: no program of its own over a second

PACKAGE = Path(__file__).resolve().parents[1] / "absynth"
MODULES = sorted(
    ".".join(p.relative_to(PACKAGE.parent).with_suffix("").parts)
    for p in PACKAGE.rglob("*.py")
    if "models" not in p.parts and p.name != "__main__.py"  # __main__ runs the CLI
)
# layer -> the layers it may not import
FORBIDDEN = {
    "sim": {"store", "study", "report", "cli"},
    "store": {"study", "report", "cli"},
    "study": {"cli"},
    "report": {"study", "cli"},
    "study.config": {"study.commands", "store", "report", "cli"},
    "study.analysis": {"study.commands", "store", "report", "cli"},
}


def _room(path):
    """``sim``, ``study.config``, ...: the layer of a module, with study's rooms."""
    parts = path.relative_to(PACKAGE).parts
    if parts[0] == "study" and len(parts) > 2:
        return f"study.{parts[1]}"
    return parts[0].removesuffix(".py")


def _forbidden(room, name):
    """Whether module ``name`` (absynth.X.Y...) is in a room that ``room`` may not import."""
    target = name.split(".")[1:]
    return any(target[: len(bad.split("."))] == bad.split(".") for bad in FORBIDDEN.get(room, ()))


def _absynth_imports(path):
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (a.name for a in node.names if a.name.startswith("absynth."))
        elif isinstance(node, ast.ImportFrom) and (node.module or "").startswith("absynth."):
            yield node.module


@pytest.mark.parametrize("module", MODULES)
def test_every_module_imports(module):
    importlib.import_module(module.removesuffix(".__init__"))


def test_no_layer_imports_one_above_it():
    wrong = []
    for path in PACKAGE.rglob("*.py"):
        room = _room(path)
        for name in _absynth_imports(path):
            if _forbidden(room, name):
                wrong.append(f"{path.relative_to(PACKAGE.parent)} imports {name}")
    assert not wrong, wrong
