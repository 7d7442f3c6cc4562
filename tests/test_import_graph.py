"""The layering docs/design.md promises (section 2, the module map), checked on the code:
every import in ``scjax/`` (lazy ones inside functions included; ``if TYPE_CHECKING:``
blocks are annotations and are skipped) goes to a module of the same layer or a layer
above, and no chain of imports comes back to where it started."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "scjax"
DESIGN = ROOT / "docs" / "design.md"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING")


class _Imports(ast.NodeVisitor):
    def __init__(self, module: str):
        self.module, self.found = module, set()
        self.is_package = MODULES[module].name == "__init__.py"

    def visit_If(self, node):
        if _is_type_checking(node.test):
            for child in node.orelse:
                self.visit(child)
            return
        self.generic_visit(node)

    def visit_Import(self, node):
        self.found.update(a.name for a in node.names)

    def visit_ImportFrom(self, node):
        base = node.module or ""
        if node.level:
            pkg = self.module.split(".")
            if not self.is_package:
                pkg = pkg[:-1]
            pkg = pkg[:len(pkg) - node.level + 1]
            base = ".".join([*pkg, base] if base else pkg)
        for alias in node.names:
            full = f"{base}.{alias.name}"
            self.found.add(full if full in MODULES else base)


def _owner(name: str) -> str | None:
    """The scjax module ``name`` is (or lies in)."""
    while name not in MODULES and "." in name:
        name = name.rsplit(".", 1)[0]
    return name if name in MODULES else None


def import_graph() -> dict[str, set[str]]:
    """``{module: the scjax modules it imports}`` over every file of scjax/."""
    graph = {}
    for module, path in MODULES.items():
        visitor = _Imports(module)
        visitor.visit(ast.parse(path.read_text(encoding="utf-8"), str(path)))
        graph[module] = {m for name in visitor.found if name.split(".")[0] == "scjax"
                         if (m := _owner(name)) is not None and m != module}
    return graph


def layer_table() -> dict[str, int]:
    """``{module or package: layer}`` from the module map of docs/design.md."""
    text = DESIGN.read_text(encoding="utf-8")
    section = text[text.index("## 2. Module map"):text.index("## 3.")]
    layers = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 4 and cells[0].isdigit():
            for name in re.findall(r"`([\w.]+)`", cells[1]):
                layers[name] = int(cells[0])
    return layers


def layer_of(module: str, layers: dict[str, int]) -> int:
    """The layer of the most specific row naming ``module`` or a package above it."""
    name = module
    while name not in layers:
        if "." not in name:
            raise KeyError(module)
        name = name.rsplit(".", 1)[0]
    return layers[name]


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_every_module_has_a_row_in_the_module_map():
    layers = layer_table()
    assert len(layers) >= 20
    missing = []
    for module in MODULES:
        try:
            layer_of(module, layers)
        except KeyError:
            missing.append(module)
    assert not missing, f"docs/design.md's module map has no row for {missing}"


def test_no_import_goes_up_a_layer():
    layers = layer_table()
    upward = [f"{a} (layer {layer_of(a, layers)}) imports {b} (layer {layer_of(b, layers)})"
              for a, deps in import_graph().items() for b in sorted(deps)
              if layer_of(b, layers) > layer_of(a, layers)]
    assert not upward, "\n".join(upward)


def test_no_import_cycle():
    cycles = _cycles(import_graph())
    assert not cycles, cycles


@pytest.mark.parametrize("source, found", [
    ("from scjax.sweep import keys\n", {"scjax.sweep.keys"}),
    ("from . import base\n", {"scjax.sweep.products.base"}),
    ("from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from scjax import sweep\n", set()),
    ("def f():\n    import scjax.channel\n", {"scjax.channel"}),
])
def test_the_walker_sees_lazy_and_relative_imports_and_skips_annotations(source, found):
    visitor = _Imports("scjax.sweep.products.schemes")
    visitor.visit(ast.parse(source))
    assert {m for n in visitor.found if (m := _owner(n))} == found


def test_a_cycle_is_found():
    assert _cycles({"a": {"b"}, "b": {"a"}, "c": set()}) == [["a", "b"]]
