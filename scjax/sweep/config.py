"""A sweep resolved once: sweep file + command-line overrides -> validated settings.

Sweep files (TOML, read with :mod:`tomllib`) live in ``sweeps/``::

    description = "..."
    [settings]                 # values for keys; keys not named keep their defaults
    geometries = 10000
    [[schemes]]                # one grid of the scheme comparison (results, Table II);
    power = [4, 8, 12]         # a list is an axis, a scalar a fixed value; several
    [[schemes]]                # [[schemes]] grids give the union of their products
    bandwidth = [100, 150, 200]
    [table1]                   # Table I: collaborators added by distance (own option: cavs)
    cavs = [1, 2, 3, 4]
    [min_bandwidth]            # minimum bandwidth vs power (own option: schemes)
    power = [2, 4, 8, 12, 16]
    [score_distance]           # Fig. 2-style score vs distance (max_distance, n_distances)

Each product section may be one table or an array of tables (grids); it runs when present.

Command line (Hydra's basic grammar): ``key=value`` or ``key=a,b,c``. A key given on the
command line replaces that key everywhere in the sweep: it is taken out of every grid and
its value(s) become an axis of every grid, so several keys give the cartesian product and
keys not given keep the sweep's values (or their defaults). Without ``--sweep`` the sweep
is ``default`` (both halves of Table II, Table I, the minimum-bandwidth curve and the
score figure) when no key has a list, and ``point`` (the scheme comparison alone) when one
does, so ``power=4,8,12`` is exactly the power half of Table II.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import itertools
from pathlib import Path
from typing import Any

from scjax.errors import InputError
from scjax.sweep.files import (  # noqa: F401 (sweeps_dir, known_sweeps: re-exported)
    _display_path,
    _load_toml,
    check_out_dir,
    default_out,
    find_sweep,
    known_sweeps,
    short,
    sweeps_dir,
)
from scjax.sweep.keys import KEYS, check_point, defaults, format_value, keys_of
from scjax.sweep.products import PRODUCTS, SECTIONS

#: The product sections of a sweep file, in order (:data:`scjax.sweep.products.SECTIONS`).
KINDS = SECTIONS


def product_stages(kind: str) -> tuple[str, ...]:
    """The stages (:data:`scjax.sweep.keys.STAGES`) product ``kind`` runs. A key changes a
    product's numbers exactly when it declares one of them (``Key.stages``); two settings
    that differ only in other keys are one."""
    return PRODUCTS[kind].stages


@dataclasses.dataclass(frozen=True)
class Study:
    """One product of a sweep and its settings.

    Attributes:
        kind: ``schemes`` | ``table1`` | ``min_bandwidth`` | ``score_distance``.
        points: the distinct settings, each a full ``{key: value}`` dict in the keys' units
            as typed (what config.json records; ``keys.Settings.from_values`` gives the
            typed settings in SI units that the stages read).
        options: the product's own options (``cavs``, ``schemes``, ...).
        varying: keys (besides the product's fixed columns) whose value differs between
            points; they become columns of the product's tables.
    """

    kind: str
    points: tuple[dict[str, Any], ...]
    options: dict[str, Any]
    varying: tuple[str, ...]

    @property
    def columns(self) -> tuple[str, ...]:
        return PRODUCTS[self.kind].fixed_columns + self.varying


@dataclasses.dataclass(frozen=True)
class Plan:
    """A fully resolved, validated sweep."""

    name: str
    source: str
    source_sha256: str
    description: str
    overrides: tuple[str, ...]
    settings: dict[str, Any]
    studies: tuple[Study, ...]
    out: Path

    def study(self, kind: str) -> Study | None:
        return next((s for s in self.studies if s.kind == kind), None)

    def to_json(self) -> dict[str, Any]:
        """The resolved configuration as JSON-ready data (scene mixes as lists)."""
        return {
            "sweep": self.name,
            "source": self.source,
            "source_sha256": self.source_sha256,
            "description": self.description,
            "overrides": list(self.overrides),
            "settings": _jsonable(self.settings),
            "units": {k.name: k.unit for k in KEYS.values() if k.unit},
            "studies": [
                {
                    "kind": s.kind,
                    "options": _jsonable(s.options),
                    "varying": list(s.varying),
                    "points": [_jsonable(p) for p in s.points],
                }
                for s in self.studies
            ],
        }


def _jsonable(obj):
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, tuple | list):
        return [_jsonable(v) for v in obj]
    return obj


# --- Command line ---------------------------------------------------------------------


def parse_overrides(args: list[str] | tuple[str, ...]) -> dict[str, tuple]:
    """``["power=4,8", "seed=1"]`` -> ``{"power": (4.0, 8.0), "seed": (1,)}`` (validated)."""
    out: dict[str, tuple] = {}
    for arg in args:
        name, sep, text = arg.partition("=")
        name = name.strip()
        if not sep or not name:
            raise InputError(f"{arg}: expected key=value or key=a,b,c")
        if name not in KEYS:
            raise InputError(f"{arg}: unknown key {name!r}{did_you_mean(name)} (--help lists "
                             "the keys)")
        if name in out:
            raise InputError(f"{arg}: key {name!r} given twice")
        if text.strip() == "":
            raise InputError(f"{name}={text}: empty value")
        items = text.split(",")
        if any(item.strip() == "" for item in items):
            raise InputError(f"{name}={text}: empty list item")
        values = [KEYS[name].parse(item.strip()) for item in items]
        # A repeated value is an error, not dropped: power=8,8 deduplicated to one value
        # would silently turn the scheme comparison (a list: --sweep point) into the
        # default sweep, and a repeat is most likely a typo (8,18).
        for i, value in enumerate(values):
            if value in values[:i]:
                first = items[values.index(value)].strip()
                raise InputError(f"{name}={short(text, 60)}: the value "
                                 f"{short(items[i].strip(), 30)} repeats {short(first, 30)} "
                                 "(a list's values must differ)")
        out[name] = tuple(values)
    # The keys' own order, not the command line's: the same arguments in any order are
    # the same sweep (its points, its outputs and config.json, byte for byte).
    return {name: out[name] for name in KEYS if name in out}


def canonical_overrides(args: list[str] | tuple[str, ...]) -> tuple[str, ...]:
    """The ``key=value`` arguments in the keys' order (each as given, trimmed): what
    ``config.json`` records and the default output folder's name hashes."""
    order = {name: i for i, name in enumerate(KEYS)}
    return tuple(sorted((a.strip() for a in args),
                        key=lambda a: order.get(a.partition("=")[0].strip(), len(order))))


def did_you_mean(name: str) -> str:
    """``"; did you mean `power`?"`` for the key nearest an unknown name (nothing when no
    key is near)."""
    close = difflib.get_close_matches(str(name).strip().lower(), KEYS, n=1, cutoff=0.7)
    return f"; did you mean `{close[0]}`?" if close else ""


def _dedupe(values) -> tuple:
    seen: list = []
    for v in values:
        if v not in seen:
            seen.append(v)
    return tuple(seen)


# --- Sweep files ----------------------------------------------------------------------


def _parse_values(where: str, name: str, value, *, allow_list: bool) -> tuple:
    if name not in KEYS:
        raise InputError(f"{where}: unknown key {name!r}{did_you_mean(name)}")
    items = value if isinstance(value, list) else [value]
    if isinstance(value, list) and not allow_list:
        raise InputError(f"{where}: {name} must be a single value in [settings], got a list")
    if not items:
        raise InputError(f"{where}: {name}=[]: empty list")
    try:
        return _dedupe(KEYS[name].parse(v) for v in items)
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None


def load_sweep(path: Path) -> dict:
    """Read and validate a sweep file's structure: ``{settings, products: {kind: (grids, options)}}``."""
    raw = _load_toml(path)
    where = path.name
    unknown = set(raw) - {"description", "settings", *KINDS}
    if unknown:
        raise InputError(f"{where}: unknown section {sorted(unknown)[0]!r} (sections: settings, "
                         f"{', '.join(KINDS)})")
    settings: dict[str, Any] = {}
    for name, value in raw.get("settings", {}).items():
        settings[name] = _parse_values(f"{where} [settings]", name, value, allow_list=False)[0]
    products = {}
    for kind in KINDS:
        if kind not in raw:
            continue
        tables = raw[kind] if isinstance(raw[kind], list) else [raw[kind]]
        product = PRODUCTS[kind]
        grids, options = [], dict(product.options)
        for table in tables:
            grid = {}
            for name, value in table.items():
                loc = f"{where} [{kind}]"
                if name in product.options:
                    options[name] = product.parse_option(loc, name, value)
                else:
                    grid[name] = _parse_values(loc, name, value, allow_list=True)
            grids.append(grid)
        products[kind] = (grids, options)
    if not products:
        raise InputError(f"{where}: no product section (one of {', '.join(KINDS)})")
    return {"description": str(raw.get("description", "")), "settings": settings,
            "products": products}


# --- Resolution -----------------------------------------------------------------------


def relevant_keys(kind: str) -> tuple[str, ...]:
    """The keys that change the numbers of product ``kind`` (declared on the keys)."""
    return keys_of(PRODUCTS[kind].stages)


def _points(kind: str, grids: list[dict], base: dict, cli: dict[str, tuple]) -> list[dict]:
    relevant = relevant_keys(kind)
    points, seen = [], set()
    for grid in grids:
        axes = {k: v for k, v in grid.items() if k not in cli}
        axes.update(cli)
        names = list(axes)
        for combo in itertools.product(*(axes[n] for n in names)):
            values = dict(base)
            values.update(zip(names, combo, strict=True))
            check_point(values)
            sig = tuple(values[k] for k in relevant)
            if sig not in seen:
                seen.add(sig)
                points.append(values)
    return points


def resolve(sweep: str | None, overrides: list[str] | tuple[str, ...], out: str | None = None,
            *, check_out: bool = True) -> Plan:
    """Resolve and validate a sweep: the only place settings are combined.

    ``check_out``: check now that the output directory can be written (the command line;
    the Python API writes nothing unless asked, and checks then)."""
    cli = parse_overrides(overrides)
    if sweep is None:
        sweep = "point" if any(len(v) > 1 for v in cli.values()) else "default"
    path = find_sweep(sweep)
    spec = load_sweep(path)
    base = defaults()
    base.update(spec["settings"])
    for name, values in cli.items():
        if len(values) == 1:
            base[name] = values[0]
    check_point(base)
    studies = []
    for kind, (grids, options) in spec["products"].items():
        pts = _points(kind, grids, base, cli)
        fixed = PRODUCTS[kind].fixed_columns
        varying = tuple(
            k for k in relevant_keys(kind)
            if k not in fixed and len({format_value(p[k]) for p in pts}) > 1
        )
        PRODUCTS[kind].check(Study(kind, tuple(pts), options, varying))
        studies.append(Study(kind, tuple(pts), options, varying))
    name = path.stem
    overrides = canonical_overrides(overrides)
    out_path = Path(out) if out is not None else default_out(name, overrides)
    if check_out:
        check_out_dir(out_path)
    return Plan(
        name=name,
        source=_display_path(path),
        source_sha256=hashlib.sha256(path.read_bytes()).hexdigest(),
        description=spec["description"],
        overrides=tuple(overrides),
        settings=base,
        studies=tuple(studies),
        out=out_path,
    )
