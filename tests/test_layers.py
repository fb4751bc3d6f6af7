"""The package is laid out as its data flow: the README's package map is the law, and the code
obeys it.

* every module of ``elgain_opt`` is listed in the map, and every listed module exists;
* no module imports a later stage (every ``import``, function-local ones included; imports
  under ``if TYPE_CHECKING:`` are only for type checkers and are skipped);
* the model stage imports no CasADi (nor cvxpy): it is SymPy only;
* no function shadows a module: after importing everything, ``package.name`` is a module for
  every submodule ``name``.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import pkgutil
import re
from pathlib import Path

import pytest

import elgain_opt

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "elgain_opt"
MAP = (ROOT / "README.md").read_text().split("## Package map", 1)[1]
ROWS = [line for line in MAP.splitlines() if line.startswith("| ") and "`elgain_opt" in line]
# modules of the model stage must not import these (SymPy only)
MODEL_FORBIDDEN = ("casadi", "cvxpy", "clarabel")


def _stages() -> list[tuple[str, str, set[str]]]:
    out = []
    for row in ROWS:
        stage, package, modules = (c.strip() for c in row.strip("|").split("|")[:3])
        pkg = re.findall(r"`([\w.]+)`", package)[0]
        names = set(re.findall(r"`([A-Za-z_]\w*)`", modules))
        out.append((stage, pkg, names))
    return out


STAGES = _stages()


def _stage_of(module: str) -> int | None:
    """Index of the stage a dotted module name belongs to (None: not ours or the facade)."""
    parts = module.split(".")
    if parts[0] != "elgain_opt" or len(parts) == 1:
        return None
    for i, (_, pkg, names) in enumerate(STAGES):
        if pkg == "elgain_opt":
            if len(parts) == 2 and parts[1] in names:
                return i
        elif module == pkg or module.startswith(pkg + "."):
            return i
    return None


def _modules() -> list[tuple[str, Path]]:
    out = []
    for path in sorted(PKG.rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out.append((".".join(parts), path))
    return out


def _is_type_checking(node: ast.If) -> bool:
    t = node.test
    return (isinstance(t, ast.Name) and t.id == "TYPE_CHECKING") or (
        isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING")


def _imports(module: str, path: Path) -> list[tuple[int, str]]:
    """(line, absolute module) of every runtime import in a file."""
    tree = ast.parse(path.read_text())
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    found: list[tuple[int, str]] = []

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _is_type_checking(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            found.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.append((node.lineno, target))
            # "from package import submodule" imports the submodule too
            found.extend((node.lineno, f"{target}.{a.name}") for a in node.names)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    return found


MODULES = _modules()


def test_the_map_lists_every_module_and_only_real_ones():
    listed = {(pkg, name) for _, pkg, names in STAGES for name in names}
    present = set()
    for module, path in MODULES:
        if module == "elgain_opt" or module == "elgain_opt.__main__":
            continue  # the facade knows every stage; __main__ is `python -m elgain_opt`
        if path.name == "__init__.py" and _stage_of(module) is not None:
            continue
        pkg, name = module.rsplit(".", 1)
        present.add((pkg, name))
        assert (pkg, name) in listed, f"{module} is not in the README's package map"
    assert listed <= present, f"the map lists missing modules: {sorted(listed - present)}"


@pytest.mark.parametrize("module,path", MODULES, ids=[m for m, _ in MODULES])
def test_no_import_from_a_later_stage(module, path):
    own = _stage_of(module)
    if own is None:
        return
    bad = []
    for line, target in _imports(module, path):
        other = _stage_of(target)
        if other is not None and other > own:
            bad.append(f"line {line}: {target} (stage '{STAGES[other][0]}')")
        if STAGES[own][1] == "elgain_opt.model" and target.split(".")[0] in MODEL_FORBIDDEN:
            bad.append(f"line {line}: {target} (the model stage is SymPy only)")
    assert not bad, f"{module} (stage '{STAGES[own][0]}') imports: " + "; ".join(bad)


def test_the_layer_check_catches_a_late_import(tmp_path):
    """The walker sees function-local imports and skips only typing-only ones."""
    src = tmp_path / "mod.py"
    src.write_text("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n"
                   "    from ..design.spec import PerformanceSpec\n"
                   "def f():\n    from ..simulate import horizon\n")
    targets = [t for _, t in _imports("elgain_opt.model.mod", src)]
    assert "elgain_opt.simulate" in targets and "elgain_opt.simulate.horizon" in targets
    assert not any(t.startswith("elgain_opt.design") for t in targets)


def test_no_function_shadows_a_module():
    infos = [i for i in pkgutil.walk_packages(elgain_opt.__path__, "elgain_opt.")
             if i.name != "elgain_opt.__main__"]  # running it would run the CLI
    for info in infos:
        importlib.import_module(info.name)
    for info in infos:
        parent, name = info.name.rsplit(".", 1)
        value = getattr(importlib.import_module(parent), name)
        assert inspect.ismodule(value), f"{parent}.{name} is {value!r}, not the module"


def test_stage_packages_are_modules_and_their_entry_points():
    import elgain_opt.design as d

    assert inspect.ismodule(d) and inspect.ismodule(elgain_opt.certify)
    assert d.design.__module__ == "elgain_opt.design.gain_design"
    assert callable(elgain_opt.design) and callable(elgain_opt.simulate)
