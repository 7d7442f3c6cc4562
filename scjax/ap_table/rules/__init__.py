"""Join rules: how a table's cells give the AP of a configuration whose collaborators each
have their own distance, budget and data age.

Every rule implements :class:`~scjax.ap_table.rules.base.JoinRule` (``fit(cells)`` once,
then ``predict(query)``) and is looked up once, by the name a table's provenance records
as ``join_rule``, with :func:`get`. The library holds the rules its tables use:

``mitigated_count`` (:mod:`.mitigated_count`)
    tables built by :mod:`scjax.perception.build_table` (the shipped default);
``uniform`` (:mod:`.uniform`)
    tables imported from OpenCOOD runs (:mod:`scjax.perception.opencood`);
``second_order`` (:mod:`.second_order`)
    small noisy built tables whose baselines do not rise in n (the builder's ``--quick``).

Rules earlier tables used (``first_order``, ``second_order_delivered``,
``effective_count``) live beside the benchmarks that still compare them
(``benchmarks/_superseded_rules.py``), behind the same interface.
"""

from __future__ import annotations

from scjax.ap_table.rules.base import JoinRule, Query
from scjax.ap_table.rules.mitigated_count import MitigatedCount
from scjax.ap_table.rules.second_order import SecondOrder
from scjax.ap_table.rules.uniform import Uniform
from scjax.errors import TableError

__all__ = ["RULES", "SUPERSEDED", "JoinRule", "MitigatedCount", "Query", "SecondOrder",
           "Uniform", "get"]

RULES: dict[str, type] = {r.name: r for r in (MitigatedCount, Uniform, SecondOrder)}
SUPERSEDED = ("first_order", "second_order_delivered", "effective_count")


def get(name, source="") -> type:
    """The rule class named ``name``.

    Raises:
        TableError: no such rule (one line; a superseded rule's name says so).
    """
    if name in RULES:
        return RULES[name]
    where = f"{source}: " if source else ""
    known = ", ".join(RULES)
    if name in SUPERSEDED:
        raise TableError(f"{where}join_rule {name!r} is superseded; the library reads "
                         f"{known} (benchmarks/_superseded_rules.py keeps it for comparison)")
    raise TableError(f"{where}unknown join_rule {str(name)[:80]!r} (known: {known})")
