"""Sweep configuration: keys, the override grammar, sweep files, resolution, bad input.

No pipeline runs here (see tests/test_sweep_run.py); every bad input must be refused
before any work, with exit code 2, one line naming the key and the value, nothing written.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import typing

import pytest

from scjax.errors import InputError
from scjax.sweep import cli, config, keys

# --- keys ------------------------------------------------------------------------------


def test_defaults_follow_the_paper_settings():
    d = keys.defaults()
    assert d["power"] == 8.0 and d["bandwidth"] == 200.0  # Sec. V-C: 8 mW, 200 MHz
    assert d["subchannels"] == 3 and d["n_cavs"] == (3, 4)
    assert (d["threshold_3cav"], d["threshold_4cav"], d["distance_factor"]) == (0.4, 0.3, 0.5)
    assert d["geometries"] == 10_000


@pytest.mark.parametrize(
    ("name", "text", "value"),
    [("power", "4", 4.0), ("power", "12.5", 12.5), ("geometries", "1e6", 1_000_000),
     ("n_cavs", "3+4", (3, 4)), ("n_cavs", "4+3", (3, 4)), ("n_cavs", "3", (3,)),
     ("joint_power", "true", True), ("coverage", "exact", "exact"), ("seed", "7", 7)],
)
def test_key_parses_text(name, text, value):
    assert keys.KEYS[name].parse(text) == value


def test_key_parses_toml_values_like_text():
    assert keys.KEYS["power"].parse(4) == keys.KEYS["power"].parse("4")
    assert keys.KEYS["geometries"].parse(200) == 200
    with pytest.raises(InputError, match="geometries=true"):
        keys.KEYS["geometries"].parse(True)


def test_format_value_inverts_parse():
    for name, key in keys.KEYS.items():
        assert key.parse(keys.format_value(key.default)) == key.default, name


def test_help_lists_every_key_with_unit_and_default(capsys):
    with pytest.raises(SystemExit) as exc:
        cli.main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out.split("keys (default, unit, meaning):")[1]
    for name, key in keys.KEYS.items():
        line = next(ln for ln in text.splitlines() if ln.strip().startswith(name + " "))
        assert key.describe_default() in line
        if key.unit:
            assert key.unit in line


# --- typed settings ---------------------------------------------------------------------

#: The SI field suffix and factor of each unit a key is typed in (units.py's conventions).
SI = {"mW": ("_mw", 1.0), "MHz": ("_hz", 1e6), "m": ("_m", 1.0), "Mbit": ("_bits", 1e6),
      "ms": ("_s", 1e-3), "dBm/Hz": ("_dbm_hz", 1.0), "dB": ("_db", 1.0), "dBi": ("_dbi", 1.0)}


def test_every_key_names_its_field_with_its_si_unit():
    fields = [k.field for k in keys.KEYS.values()]
    assert len(set(fields)) == len(fields)
    assert [f.name for f in dataclasses.fields(keys.Settings)] == fields
    for key in keys.KEYS.values():
        if key.unit:
            suffix, factor = SI[key.unit]
            assert key.field.endswith(suffix) and key.to_si == factor, key.name
        else:
            assert key.to_si == 1.0, key.name


def test_settings_are_frozen_typed_and_converted_once():
    s = keys.Settings.from_values(keys.defaults() | {"bandwidth": 150.0, "frame_interval": 50.0,
                                                     "frame": 10.0, "power": 4.0})
    assert s.bandwidth_hz == 150e6 and s.frame_bits == 10e6 and s.tx_power_mw == 4.0
    assert s.frame_interval_s == pytest.approx(0.05, rel=1e-15)
    assert s.n_cavs == (3, 4) and s.n_geometries == 10_000 and s.clamp_latency is True
    hints = typing.get_type_hints(keys.Settings)  # what a type checker reads
    for f in dataclasses.fields(s):
        kind = tuple if hints[f.name] == tuple[int, ...] else hints[f.name]
        assert isinstance(getattr(s, f.name), kind), f.name
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.tx_power_mw = 8.0
    assert keys.as_settings(s) is s
    with pytest.raises(InputError, match="no value for key 'power'"):
        keys.Settings.from_values({})


def test_a_stage_sees_only_its_declared_keys():
    s = keys.Settings.from_values(keys.defaults())
    judge = s.view("judger")
    assert {f.name for f in dataclasses.fields(judge)} == {
        "threshold_3cav", "threshold_4cav", "distance_factor", "d_max_m"}
    with pytest.raises(AttributeError):
        judge.tx_power_mw  # noqa: B018
    assert hash(s.view(*keys.SCENE_STAGES)) == hash(
        dataclasses.replace(s, tx_power_mw=1.0).view(*keys.SCENE_STAGES))
    with pytest.raises(ValueError, match="stage"):
        s.view("nonsense")


def test_which_keys_change_a_product_follows_from_the_stages():
    assert set(keys.KEYS) - set(config.relevant_keys("schemes")) == {
        "alpha_target", "min_bandwidth_quantile"}
    assert set(config.relevant_keys("min_bandwidth")) >= {"power", "alpha_target", "solver"}
    assert not {"bandwidth", "subchannels", "ap_table", "bootstrap"} & set(
        config.relevant_keys("min_bandwidth"))
    assert not {"threshold_3cav", "bootstrap", "ci"} & set(config.relevant_keys("table1"))
    assert "power" not in config.relevant_keys("score_distance")


# --- override grammar -------------------------------------------------------------------


def test_parse_overrides_lists_and_singles():
    got = config.parse_overrides(["power=4,8,12", "seed=3", "n_cavs=3+4,4"])
    assert got == {"power": (4.0, 8.0, 12.0), "seed": (3,), "n_cavs": ((3, 4), (4,))}


@pytest.mark.parametrize("arg, shown", [("power=4,4,8", "the value 4 repeats 4"),
                                        ("power=8,8.0", "the value 8.0 repeats 8"),
                                        ("n_cavs=3+4,4+3", "the value 4+3 repeats 3+4")])
def test_a_list_that_repeats_a_value_is_an_error_naming_the_key(arg, shown):
    # Dropped before, power=8,8 turned the scheme comparison (a list: --sweep point) into
    # the default sweep without a word.
    with pytest.raises(InputError) as e:
        config.parse_overrides([arg])
    assert str(e.value) == f"{arg}: {shown} (a list's values must differ)"


def test_the_same_arguments_in_any_order_are_the_same_sweep(tmp_path):
    args = ["bandwidth=100,200", "seed=3", "power=4,8", "geometries=40"]
    plans = [config.resolve(None, order, str(tmp_path / "o"))
             for order in (args, args[::-1], args[1:] + args[:1])]
    texts = {json.dumps(p.to_json(), sort_keys=False) for p in plans}
    assert len(texts) == 1  # config.json's bytes, its points' order included
    assert plans[0].overrides == ("power=4,8", "bandwidth=100,200", "geometries=40", "seed=3")
    assert len({config.default_out("point", p.overrides) for p in plans}) == 1


@pytest.mark.parametrize(
    ("arg", "needle"),
    [("power", "expected key=value"), ("=4", "expected key=value"),
     ("foo=1", "unknown key 'foo'"), ("power=", "power=: empty value"),
     ("power=4,", "empty list item"), ("power=,4", "empty list item")],
)
def test_parse_overrides_rejects(arg, needle):
    with pytest.raises(InputError, match=needle):
        config.parse_overrides([arg])


def test_parse_overrides_rejects_a_key_twice():
    with pytest.raises(InputError, match="given twice"):
        config.parse_overrides(["power=4", "power=8"])


# --- resolution -------------------------------------------------------------------------


def _settings(study):
    return [(p["power"], p["bandwidth"]) for p in study.points]


def test_default_sweep_has_every_product(tmp_path):
    plan = config.resolve(None, [], str(tmp_path / "o"))
    assert plan.name == "default"
    assert [s.kind for s in plan.studies] == ["schemes", "table1", "min_bandwidth", "score_distance"]
    # Both halves of Table II; the shared 8 mW / 200 MHz setting runs once.
    assert _settings(plan.study("schemes")) == [(4, 200), (8, 200), (12, 200), (8, 100), (8, 150)]
    assert plan.study("schemes").columns == ("power", "bandwidth")
    assert plan.study("table1").options["cavs"] == (1, 2, 3, 4)


def test_a_list_on_the_command_line_runs_that_grid_alone(tmp_path):
    plan = config.resolve(None, ["power=4,8,12"], str(tmp_path / "o"))
    assert plan.name == "point" and [s.kind for s in plan.studies] == ["schemes"]
    assert _settings(plan.study("schemes")) == [(4, 200), (8, 200), (12, 200)]
    plan = config.resolve(None, ["bandwidth=100,150,200"], str(tmp_path / "o"))
    assert _settings(plan.study("schemes")) == [(8, 100), (8, 150), (8, 200)]


def test_several_keys_give_the_cartesian_product(tmp_path):
    plan = config.resolve(None, ["power=4,8", "bandwidth=100,200", "seed=1"], str(tmp_path / "o"))
    assert _settings(plan.study("schemes")) == [(4, 100), (4, 200), (8, 100), (8, 200)]
    assert all(p["seed"] == 1 for p in plan.study("schemes").points)


def test_a_command_line_key_replaces_it_everywhere(tmp_path):
    plan = config.resolve("table2", ["power=4"], str(tmp_path / "o"))
    assert _settings(plan.study("schemes")) == [(4, 200), (4, 100), (4, 150)]
    plan = config.resolve(None, ["geometries=200"], str(tmp_path / "o"))
    assert plan.name == "default"
    assert all(p["geometries"] == 200 for s in plan.studies for p in s.points)
    assert plan.study("min_bandwidth").points[0]["power"] == 2


def test_irrelevant_keys_do_not_duplicate_settings(tmp_path):
    plan = config.resolve("min_bandwidth", ["bandwidth=100,200"], str(tmp_path / "o"))
    assert len(plan.study("min_bandwidth").points) == 8  # the power axis only
    plan = config.resolve("table1", ["threshold_3cav=0.2,0.4"], str(tmp_path / "o"))
    assert len(plan.study("table1").points) == 1  # Table I runs no judger
    plan = config.resolve("default", ["subchannels=4,5"], str(tmp_path / "o"))
    assert len(plan.study("min_bandwidth").points) == 6  # nor does the minimum bandwidth split
    assert len(plan.study("schemes").points) == 10


def test_varying_keys_become_columns(tmp_path):
    plan = config.resolve(None, ["threshold_3cav=0.2,0.4"], str(tmp_path / "o"))
    assert plan.study("schemes").columns == ("power", "bandwidth", "threshold_3cav")


def test_every_shipped_sweep_resolves(tmp_path):
    for name in config.known_sweeps():
        plan = config.resolve(name, [], str(tmp_path / name))
        assert plan.studies, name
        assert plan.to_json()["sweep"] == name


def test_sweep_by_path_and_file_errors(tmp_path):
    good = tmp_path / "mine.toml"
    good.write_text("[[schemes]]\npower = [1, 2]\n[settings]\ngeometries = 50\n")
    plan = config.resolve(str(good), [], str(tmp_path / "o"))
    assert plan.name == "mine" and len(plan.study("schemes").points) == 2
    cases = {
        "[[schemes]]\npower = [0]\n": "power=0: must be > 0",
        "[[schemes]]\nfoo = 1\n": "unknown key 'foo'",
        "[bogus]\n": "unknown section 'bogus'",
        "[settings]\npower = [1, 2]\n": "single value",
        "[settings]\ngeometries = 10\n": "no product section",
        "[[schemes]]\npower = []\n": "empty list",
        "[table1]\ncavs = [0, 9]\n": "cavs=",
        "[[schemes]\n": "not valid TOML",
    }
    for text, needle in cases.items():
        bad = tmp_path / "bad.toml"
        bad.write_text(text)
        with pytest.raises(InputError, match=needle.replace("[", r"\[")):
            config.resolve(str(bad), [], str(tmp_path / "o"))


def test_default_out_is_per_configuration():
    assert str(config.default_out("default", [])) == os.path.join("outputs", "default")
    a = config.default_out("point", ["power=4,8"])
    assert a == config.default_out("point", ["power=4,8"]) != config.default_out("point", ["power=4"])


# --- bad input through the command line -------------------------------------------------

BAD_INPUT = [
    (["foo=1"], "foo"),
    (["power=abc"], "power=abc"),
    (["power=nan"], "power=nan"),
    (["bandwidth=NaN"], "bandwidth=NaN"),
    (["power=0"], "power=0"),
    (["power=-4"], "power=-4"),
    (["bandwidth=0"], "bandwidth=0"),
    (["bandwidth=-100"], "bandwidth=-100"),
    (["power="], "power="),
    (["power=4,,12"], "power=4,,12"),
    (["bandwidth=100,"], "bandwidth=100,"),
    (["threshold_3cav=1.5"], "threshold_3cav=1.5"),
    (["threshold_4cav=-0.1"], "threshold_4cav=-0.1"),
    (["distance_factor=2"], "distance_factor=2"),
    (["geometries=0"], "geometries=0"),
    (["geometries=-5"], "geometries=-5"),
    (["--sweep", "no_such_sweep"], "no_such_sweep"),
    (["d_single=90"], "d_single=90"),
    (["n_cavs=6"], "n_cavs=6"),
    (["seed=x"], "seed=x"),
]


@pytest.mark.parametrize(("argv", "needle"), BAD_INPUT)
def test_bad_input_exits_2_with_one_line_and_writes_nothing(argv, needle, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err and "Traceback" not in err
    assert list(tmp_path.iterdir()) == []


def test_unwritable_output_directory_exits_2(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    for out in (blocker, blocker / "sub"):
        assert cli.main(["--out", str(out), "geometries=10"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"--out={out}" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]


@pytest.mark.skipif(hasattr(os, "geteuid") and os.geteuid() == 0, reason="root may write anywhere")
def test_read_only_output_directory_exits_2(tmp_path, capsys):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        assert cli.main(["--out", str(ro / "out")]) == 2
        assert "--out=" in capsys.readouterr().err
        assert list(ro.iterdir()) == []
    finally:
        ro.chmod(0o700)


def test_module_entry_point_exit_code_and_single_line(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "scjax.sweep", "power=4,nan"], cwd=tmp_path,
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "python -m scjax.sweep: error: power=nan: must be a finite number (mW)"]
    assert proc.stdout == "" and list(tmp_path.iterdir()) == []
