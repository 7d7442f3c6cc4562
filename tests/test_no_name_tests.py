"""Strategies are objects (docs/design.md, "Strategies are objects"; issue 24): no module
under ``scjax/sweep/`` tests a scheme's, an allocation rule's or a channel or coverage
model's name, or which product a task is, and none calls a method looked up by a computed
name (``getattr(self, name)(...)``). The walk is over
the source (ast), so a new comparison cannot slip in."""

from __future__ import annotations

import ast
from pathlib import Path

from scjax import channel, coverage
from scjax.allocation import SCHEMES
from scjax.allocation.minbw import MIN_BANDWIDTH_RULES_BY_NAME
from scjax.allocation.schemes import RULES
from scjax.sweep.products import PRODUCTS

SWEEP = Path(__file__).resolve().parents[1] / "scjax" / "sweep"
#: Names whose comparison would be a switch on a strategy.
STRATEGY_NAMES = (set(SCHEMES) | set(RULES) | set(MIN_BANDWIDTH_RULES_BY_NAME)
                  | set(channel.FADINGS) | set(channel.BLOCKAGES) | set(coverage.METHODS))


def _constants(node) -> list:
    if isinstance(node, ast.Constant):
        return [node.value]
    if isinstance(node, ast.Tuple | ast.List | ast.Set):
        return [e.value for e in node.elts if isinstance(e, ast.Constant)]
    return []


def _attribute(node) -> str | None:
    return node.attr if isinstance(node, ast.Attribute) else None


def name_tests(source: str) -> list[tuple[int, str]]:
    """``(line, what)`` of every name test in ``source``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Compare):
            sides = [node.left, *node.comparators]
            for side in sides:
                for value in _constants(side):
                    if value in STRATEGY_NAMES:
                        found.append((node.lineno, f"compares with {value!r}"))
                    if value in PRODUCTS and any(_attribute(o) in ("kind", "product")
                                                 for o in sides if o is not side):
                        found.append((node.lineno, f"tests the product {value!r}"))
        # a method looked up by a computed name and called: getattr(self, name)(...)
        inner = node.func if isinstance(node, ast.Call) else None
        if (isinstance(inner, ast.Call) and isinstance(inner.func, ast.Name)
                and inner.func.id == "getattr" and len(inner.args) >= 2
                and isinstance(inner.args[0], ast.Name) and inner.args[0].id == "self"
                and not isinstance(inner.args[1], ast.Constant)):
            found.append((node.lineno, "getattr(self, <name>)(...)"))
    return found


def test_no_module_under_sweep_tests_a_name():
    found = [f"{p.relative_to(SWEEP.parent)}:{line}: {what}"
             for p in sorted(SWEEP.rglob("*.py")) for line, what in name_tests(p.read_text())]
    assert not found, "\n".join(found)


def test_the_walk_finds_the_switches_it_forbids():
    assert name_tests('if scheme == "SmartCooper":\n    pass\n') == [(1, "compares with 'SmartCooper'")]
    assert name_tests('x = rule in ("max_min", "equal_split")\n')
    assert name_tests('if key.kind == "table1":\n    pass\n') == [(1, "tests the product 'table1'")]
    assert name_tests("rows = getattr(self, METHOD[kind])(s)\n") == [
        (1, "getattr(self, <name>)(...)")]
    assert name_tests("v = getattr(self, field.name)\n") == []  # a field, not a method
    assert name_tests('if name == "schemes":\n    pass\n') == []  # an option of that name
