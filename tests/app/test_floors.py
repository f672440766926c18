"""The app's floors (docs/ARCHITECTURE.md): server < render < state < components, each a folder.

Read from the source with ``ast`` (nothing is imported): a module imports app modules of its
own floor or of floors below it only, render and state never import Panel, no module of the
app reaches into a private engine module, and no module is over 450 lines.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

APP = Path(__file__).resolve().parents[2] / "app"
FLOORS = ("server", "render", "state", "components")
ENTRY_POINTS = {"__init__.py", "main.py", "app_hooks.py", "report.py"}


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolved against the module's own package
                base = path.relative_to(APP.parent).with_suffix("").parts[:-node.level]
                out.add(".".join(base + ((node.module,) if node.module else ())))
            elif node.module:
                out.add(node.module)
        elif isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
    return out


def _modules():
    return sorted(p for p in APP.rglob("*.py") if "_assets" not in p.parts)


def test_every_module_lives_on_a_floor_or_is_an_entry_point():
    loose = [p.name for p in APP.glob("*.py") if p.name not in ENTRY_POINTS]
    assert loose == []
    assert {p.relative_to(APP).parts[0] for p in _modules() if p.parent != APP} == set(FLOORS)


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(APP)))
def test_a_floor_imports_only_its_own_floor_and_those_below(path):
    if path.parent == APP:
        return  # the entry points compose every floor
    floor = FLOORS.index(path.relative_to(APP).parts[0])
    above = {f"app.{name}" for name in FLOORS[floor + 1:]}
    wrong = sorted(m for m in _imports(path)
                   if any(m == a or m.startswith(a + ".") for a in above))
    assert wrong == [], f"{path.name} imports a floor above its own"


@pytest.mark.parametrize("path", _modules(), ids=lambda p: str(p.relative_to(APP)))
def test_the_app_uses_the_engines_public_names_only(path):
    private = sorted(m for m in _imports(path)
                     if m.startswith("engine.") and any(part.startswith("_")
                                                        for part in m.split(".")[1:]))
    assert private == []
    tree = ast.parse(path.read_text(encoding="utf-8"))
    reached = sorted(f"engine.{n.attr}" for n in ast.walk(tree)
                     if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name)
                     and n.value.id == "engine" and n.attr.startswith("_"))
    assert reached == []


@pytest.mark.parametrize("floor", ["render", "state", "server"])
def test_only_the_components_build_panel_objects(floor):
    users = sorted(p.name for p in (APP / floor).rglob("*.py")
                   if any(m == "panel" or m.startswith("panel.") for m in _imports(p)))
    assert users == []


def test_no_module_of_the_app_is_over_450_lines():
    long = {str(p.relative_to(APP)): n for p in _modules()
            if (n := len(p.read_text(encoding="utf-8").splitlines())) > 450}
    assert long == {}
