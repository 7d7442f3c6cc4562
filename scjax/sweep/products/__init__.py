"""The sweep's products, one module each behind one interface
(:class:`~scjax.sweep.products.base.Product`), in the order their files are written:

``schemes`` (:mod:`.schemes`)
    the scheme comparison: results.csv, contrasts.csv, Table II;
``regimes`` (:mod:`.regimes`)
    the regime map of a complete grid of the comparison (derived: no tasks);
``table1`` (:mod:`.table1`)
    Table I, collaborators added by distance under an ideal and the real channel;
``min_bandwidth`` (:mod:`.min_bandwidth`)
    the minimum required bandwidth vs power;
``score_distance`` (:mod:`.score_distance`)
    the score vs distance figure (no tasks);
``judger_fit`` (:mod:`.judger_fit`)
    the judger's thresholds fitted on one seed, reported on another (beyond the paper).

A new product is one new module with a ``PRODUCT`` object, added to :data:`PRODUCTS`; the
sweep files (:mod:`scjax.sweep.config`), the runner, the outputs and ``Results`` read it
from here. A product with a section (``section = True``) is named in sweep files by its
``name``.
"""

from __future__ import annotations

from collections.abc import Mapping
from types import MappingProxyType

from scjax.sweep.products import (
    judger_fit,
    min_bandwidth,
    regimes,
    schemes,
    score_distance,
    table1,
)
from scjax.sweep.products.base import ChunkResult, Context, Product, Reduction, Task

__all__ = ["PRODUCTS", "SECTIONS", "ChunkResult", "Context", "Product", "Reduction", "Task"]

#: Every product by name, in the order their frames are laid out and their files written.
PRODUCTS: Mapping[str, Product] = MappingProxyType({p.name: p for p in (
    schemes.PRODUCT, regimes.PRODUCT, table1.PRODUCT, min_bandwidth.PRODUCT,
    score_distance.PRODUCT, judger_fit.PRODUCT)})
#: The products a sweep file names by section, in the order of the file's sections.
SECTIONS: tuple[str, ...] = tuple(name for name, p in PRODUCTS.items() if p.section)
