"""The house (docs/architecture.md): no import circle, no import from a floor to a higher
one, stages that never import each other, and the outside libraries each in its one place.

Every ``import`` statement of the package counts, at module level or inside a function.
"""

import ast
import graphlib
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "aptlab"

FLOORS = {
    # floor: the top-level modules and packages of aptlab on it (docs/architecture.md)
    0: ("__init__", "errors", "units", "_threads", "plots", "noise"),
    1: ("config",),
    2: ("facility",),
    3: ("runlog",),
    4: ("statics", "tyre", "road", "align", "hubload"),
    5: ("logs", "twin", "fusion", "damage", "compare", "recording", "design"),
    6: ("store",),
    7: ("report",),
    8: ("pipeline",),
    9: ("nightly",),
    10: ("cli",),
    11: ("__main__",),
}
FLOOR = {part: floor for floor, parts in FLOORS.items() for part in parts}

ONLY_IN = {
    # an outside library and the one part of aptlab that may import it
    "mcap": "logs",
    "rerun": "recording",
    "pybullet": "twin._pybullet",
}


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(name: str, path: Path) -> set[str]:
    """Every module ``name`` imports: aptlab's by full name, others by their top package."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(anchor + ([base] if base else []))
            for alias in node.names:     # `from aptlab import damage` imports a module
                sub = f"{base}.{alias.name}"
                found.add(sub if sub in MODULES else base)
    return {m if m.split(".")[0] == "aptlab" else m.split(".")[0] for m in found}


GRAPH = {name: _imports(name, path) for name, path in MODULES.items()}


def _part(module: str) -> str:
    """The top-level module or package of aptlab a module belongs to."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def test_every_module_has_a_floor():
    assert sorted({_part(m) for m in MODULES} - set(FLOOR)) == []


def test_no_import_circle():
    internal = {m: {d for d in deps if d in MODULES and d != m} for m, deps in GRAPH.items()}
    graphlib.TopologicalSorter(internal).prepare()      # raises CycleError naming the circle


def test_imports_run_down_the_floors_only():
    upward = sorted(f"{m} -> {d}" for m, deps in GRAPH.items() for d in deps
                    if d in MODULES and _part(d) != _part(m) and FLOOR[_part(d)] >= FLOOR[_part(m)])
    assert upward == []


@pytest.mark.parametrize("library", sorted(ONLY_IN))
def test_an_outside_library_is_imported_in_one_place(library):
    home = "aptlab." + ONLY_IN[library]
    elsewhere = sorted(m for m, deps in GRAPH.items() if library in deps
                       and m != home and not m.startswith(home + "."))
    assert elsewhere == []


def test_the_physics_and_fusion_stay_pure_numpy():
    heavy = {"mcap", "rerun", "pybullet", "aptlab.twin"}
    for module, deps in GRAPH.items():
        if _part(module) in ("statics", "tyre", "damage", "fusion"):
            assert not {d for d in deps if d in heavy or d.startswith("aptlab.twin")}, module


MAX_MODULE_LINES = 1000
MAX_FUNCTION_LINES = 150
"""Of a function's code: its signature and body without the docstring."""


def _docstring_lines(node: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    first = node.body[0]
    if len(node.body) > 1 and isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
        return first.end_lineno - first.lineno + 1
    return 0


def test_modules_and_functions_stay_readable():
    too_long = []
    for name, path in MODULES.items():
        text = path.read_text()
        if text.count("\n") > MAX_MODULE_LINES:
            too_long.append(f"{name}: {text.count(chr(10))} lines")
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                length = node.end_lineno - node.lineno + 1 - _docstring_lines(node)
                if length > MAX_FUNCTION_LINES:
                    too_long.append(f"{name}.{node.name}: {length} lines")
    assert too_long == []
