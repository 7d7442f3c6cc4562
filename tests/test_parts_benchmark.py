"""benchmarks/parts.py: the sweep it times apart is the sweep the command line would run
(its arguments become ``scjax.run`` keys that resolve to the command line's plan)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

from scjax.sweep import config
from scjax.sweep.api import overrides_of

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("parts", ROOT / "benchmarks" / "parts.py")
parts = importlib.util.module_from_spec(_spec)
sys.modules["parts"] = parts
_spec.loader.exec_module(parts)


def test_arguments_become_keys():
    assert parts.sweep_keys(["--sweep", "point", "power=4,8", "seed=1"]) == (
        "point", {"power": ["4", "8"], "seed": "1"})
    assert parts.sweep_keys([]) == (None, {})


@pytest.mark.parametrize("preset", sorted(parts.PRESETS))
def test_each_preset_resolves_to_the_command_lines_plan(preset):
    args = list(parts.PRESETS[preset].args)
    sweep, keys = parts.sweep_keys(args)
    cli_sweep = args[args.index("--sweep") + 1] if "--sweep" in args else None
    cli = config.resolve(cli_sweep, [a for a in args if "=" in a], None, check_out=False)
    api = config.resolve(sweep, overrides_of(keys), None, check_out=False)
    assert (api.name, api.settings, api.studies) == (cli.name, cli.settings, cli.studies)
    if preset == "grid":
        assert len(api.studies[0].points) == 96


@pytest.mark.parametrize(("argv", "message"), [
    (["--sweep"], "--sweep needs a name"),
    (["power"], "power: expected key=value or --sweep NAME"),
])
def test_bad_arguments_name_themselves(argv, message):
    with pytest.raises(SystemExit, match=message):
        parts.sweep_keys(argv)


def test_loading_it_leaves_the_import_path_alone():
    """benchmarks/ holds a distributed.py: on sys.path it would hide dask's package (it did,
    and every dask test after this module's failed)."""
    import distributed

    assert str(ROOT / "benchmarks") not in sys.path
    assert Path(distributed.__file__).parent.name == "distributed"
