"""Property tests of the command line's override grammar (``key=value``, ``key=a,b,c``):
every malformed or out-of-range override exits 2 with one line naming the key and writes
nothing; every in-range value of a numeric key is accepted as typed. The physical ranges
are the keys' own (``Key.range``); the command line runs in this process (``cli.main``)."""

from __future__ import annotations

import os
import re

import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from scjax.sweep import cli, config
from scjax.sweep.keys import KEYS, format_value

NUMERIC = sorted(name for name, k in KEYS.items() if k.range is not None)
REALS = [n for n in NUMERIC if not KEYS[n].range.integer]
COUNTS = [n for n in NUMERIC if KEYS[n].range.integer]
CHOICES = {"fading": ("auto", "rayleigh", "rician", "none"), "blockage": ("geometric",
           "probabilistic", "los"), "solver": ("jax", "cvxpy"), "coverage": ("mc", "exact"),
           "normalisation": ("disk", "peak", "peer")}
ASCII_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?", re.ASCII)
PREFIX = "python -m scjax.sweep: error: "
FOREIGN_DIGITS = ["０１２３４５６７８９", "٠١٢٣٤٥٦٧٨٩", "०१२३४५६७८९", "۰۱۲۳۴۵۶۷۸۹", "𝟎𝟏𝟐𝟑𝟒𝟓𝟔𝟕𝟖𝟗"]
SETTINGS = settings(max_examples=150, deadline=None,
                    suppress_health_check=[HealthCheck.function_scoped_fixture])


def _number_text(x: float):
    return st.sampled_from([repr(x), f"{x:g}", f"{x:e}", f"{x:.17g}"])


@st.composite
def out_of_range(draw):
    name = draw(st.sampled_from(NUMERIC))
    r = KEYS[name].range
    side = draw(st.sampled_from(["low", "high"]))
    if side == "low":
        x = draw(st.floats(max_value=r.low, allow_nan=False, allow_infinity=False,
                           exclude_max=not r.low_open, width=64))
    else:
        x = draw(st.floats(min_value=r.high, allow_nan=False, allow_infinity=False,
                           exclude_min=not r.high_open, width=64))
    text = draw(_number_text(x))
    assume(ASCII_NUMBER.fullmatch(text))
    parsed = float(text)
    assume(parsed < r.low or parsed > r.high or (r.low_open and parsed == r.low)
           or (r.high_open and parsed == r.high))
    return name, text


@st.composite
def not_an_integer(draw):
    name = draw(st.sampled_from(COUNTS))
    r = KEYS[name].range
    x = draw(st.floats(min_value=r.low, max_value=r.high, allow_nan=False))
    assume(not float(x).is_integer())
    return name, repr(x)


@st.composite
def malformed_number(draw):
    name = draw(st.sampled_from(NUMERIC))
    text = draw(st.one_of(
        st.text(max_size=30).filter(lambda t: "," not in t),
        st.builds(lambda d, i: "".join(d[int(c)] for c in str(i)),
                  st.sampled_from(FOREIGN_DIGITS), st.integers(0, 10**6)),
        st.sampled_from(["nan", "NaN", "-inf", "Infinity", "1_000", "0x10", "1e", ".", "--1",
                         "1..2", "1e+", "½", "8 mW", "8mW", "true", "4+4", "\x00", "8\n"]),
        st.text(min_size=1000, max_size=5000),
    ))
    assume("," not in text and not ASCII_NUMBER.fullmatch(text.strip()))
    return name, text


@st.composite
def bad_choice(draw):
    name = draw(st.sampled_from(sorted(CHOICES)))
    text = draw(st.text(max_size=20).filter(lambda t: "," not in t))
    assume(text.strip() not in CHOICES[name])
    return name, text


@st.composite
def bad_grammar(draw):
    """Overrides that are wrong whatever their values: unknown keys, no '=', empty items,
    a key given twice (as a list of command-line words)."""
    kind = draw(st.sampled_from(["unknown", "no_equals", "empty_item", "twice", "empty_key"]))
    good = draw(st.sampled_from(["power=8", "bandwidth=100", "seed=3"]))
    if kind == "unknown":
        name = draw(st.text("abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=40))
        assume(name not in KEYS)
        return [f"{name}=1"], name
    if kind == "no_equals":
        return [good.replace("=", "")], good.split("=")[0]
    if kind == "empty_item":
        return [good + draw(st.sampled_from([",", ",,4", ", ,5"]))], good.split("=")[0]
    if kind == "twice":
        return [good, good], good.split("=")[0]
    return ["=" + good.split("=")[1]], "="


def _refused(argv, needle, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    capsys.readouterr()
    assert cli.main([*argv, "--out", str(tmp_path / "o")]) == 2
    captured = capsys.readouterr()
    err = captured.err
    assert err.count("\n") == 1 and err.startswith(PREFIX) and "Traceback" not in err, err
    assert len(err) < 600, err  # long values are cut
    assert needle in err, (needle, err)
    assert captured.out == "" and os.listdir(tmp_path) == []


@SETTINGS
@given(case=st.one_of(out_of_range(), not_an_integer(), malformed_number(), bad_choice()))
def test_every_bad_value_exits_2_with_one_line_naming_the_key(case, tmp_path, capsys,
                                                              monkeypatch):
    name, text = case
    _refused([f"{name}={text}"], f"{name}=", tmp_path, capsys, monkeypatch)


@SETTINGS
@given(case=out_of_range(), others=st.lists(st.sampled_from(["4", "8", "12"]), max_size=2))
def test_one_bad_item_in_a_list_is_enough(case, others, tmp_path, capsys, monkeypatch):
    name, text = case
    _refused([f"{name}={','.join([*others, text])}"], name, tmp_path, capsys, monkeypatch)


@SETTINGS
@given(case=bad_grammar())
def test_every_malformed_override_exits_2_with_one_line(case, tmp_path, capsys, monkeypatch):
    argv, needle = case
    _refused(argv, needle[:20], tmp_path, capsys, monkeypatch)


@SETTINGS
@given(data=st.data())
def test_every_in_range_value_is_accepted_as_typed(data):
    name = data.draw(st.sampled_from(NUMERIC))
    r = KEYS[name].range
    if r.integer:
        x = data.draw(st.integers(int(r.low), int(r.high)))
        text = data.draw(st.sampled_from([str(x), f"{x}.0", f"{x}e0"]))
    else:
        x = data.draw(st.floats(r.low, r.high, exclude_min=r.low_open,
                                exclude_max=r.high_open, allow_nan=False))
        text = repr(x)
    parsed = config.parse_overrides([f"{name}={text}"])[name]
    assert parsed == (x,)
    assert KEYS[name].parse(format_value(parsed[0])) == parsed[0]  # the canonical text too


def test_every_numeric_key_has_a_documented_range():
    help_text = cli.build_parser().format_help()
    for name in NUMERIC:
        assert KEYS[name].range.text() in help_text, name
    # Keys without a range are names, switches and the scene mix, never numbers.
    assert set(KEYS) - set(NUMERIC) == {"n_cavs", "normalisation", "coverage", "ap_table",
                                        "ap_convention", "clamp_latency", "fading", "blockage", "joint_power",
                                        "solver", "age", "late", "adjuster", "allocation",
                                        "age_charge"}


@pytest.mark.parametrize(("override", "needle"), [
    ("bandwidth=1e300", "bandwidth=1e300: must be in [0.001, 10000] (MHz)"),
    ("noise_psd=1e300", "noise_psd=1e300: must be in [-200, -100] (dBm/Hz)"),
    ("power=1e300", "power=1e300: must be in [0.001, 10000] (mW)"),
    ("frame=1e-300", "frame=1e-300: must be in [1e-06, 1000000] (Mbit)"),
    ("frame_interval=1e-300", "frame_interval=1e-300: must be in [0.01, 100000] (ms)"),
    ("noise_figure=-1e300", "noise_figure=-1e300: must be in [0, 30] (dB)"),
    ("d_max=1e300", "d_max=1e300: must be in [0.1, 2000] (m)"),
    ("antenna_gain=1000", "antenna_gain=1000: must be in [-30, 30] (dBi)"),
    ("collaborator_range=1e300", "collaborator_range=1e300: must be in [0.1, 10000] (m)"),
    ("bandwidth=１００", "bandwidth=１００: not a number"),
    ("power=٨", "power=٨: not a number"),
    ("power=" + "9" * 100_000, "(100000 characters): must be a finite number"),
    ("seed=" + "1" * 5000, "(5000 characters): must be an integer in [0, 2147483647]"),
])
def test_the_reported_absurd_values(override, needle, tmp_path, capsys, monkeypatch):
    _refused([override], needle, tmp_path, capsys, monkeypatch)
