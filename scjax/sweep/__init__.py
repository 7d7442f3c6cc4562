"""Sweeps: Table I, Table II, the minimum-bandwidth curve and the score figure in one command.

``python -m scjax.sweep`` (see :mod:`scjax.sweep.cli`). A sweep is data: a TOML file in
``sweeps/`` resolved once and validated once by :func:`resolve`, run by
:class:`Runner`, and written atomically beside its resolved configuration.
"""

from scjax.allocation import SCHEMES
from scjax.sweep.config import (
    Plan,
    Study,
    find_sweep,
    known_sweeps,
    parse_overrides,
    resolve,
)
from scjax.sweep.keys import KEYS, Key, Settings

__all__ = [
    "KEYS",
    "SCHEMES",
    "Key",
    "Plan",
    "Settings",
    "Study",
    "find_sweep",
    "known_sweeps",
    "parse_overrides",
    "resolve",
]
