"""The OpenCOOD importer: the whole manifest checked before any run is read (one line per
gap, naming the row that fills it), runs binned by collaborator distance, and the worked
example of the README (``tests/data/opencood_example``)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from scjax import ap_table, units
from scjax.errors import TableError
from scjax.perception import opencood

EXAMPLE = Path(__file__).parent / "data" / "opencood_example"
FIXTURE = Path(__file__).parent / "fixtures" / "opencood"


def _manifest(tmp_path, edit) -> Path:
    """The example's manifest after ``edit(frame) -> frame``, beside a copy of its runs."""
    root = tmp_path / "ex"
    if not root.exists():
        shutil.copytree(EXAMPLE, root)
    f = edit(pd.read_csv(EXAMPLE / "manifest.csv"))
    path = root / "edited.csv"
    f.to_csv(path, index=False)
    return path


def _fused(f):
    return f.n_collaborators > 0


GAPS = {
    "no ego alone": (lambda f: f[_fused(f)],
                     r"no run of the ego alone: add a row 'RUN,0,1,0'"),
    "no alpha 0": (lambda f: f[f.alpha != 0],
                   r"no run at alpha=0 .*add rows such as 'runs/ego_only,1,0,0,0,52\.5', one "
                   r"per n, latency_ms and distance bin$"),
    "no alpha 1": (lambda f: f[~(_fused(f) & (f.alpha == 1))],
                   r"no run at alpha=1 \(raw data.*'RUN,1,1,0,0,52\.5'"),
    "no fresh runs": (lambda f: f[~(_fused(f) & (f.latency_ms == 0))],
                      r"no run at latency_ms=0 .*'RUN,1,1,0'"),
    "a hole": (lambda f: f.drop(index=f[(f.n_collaborators == 2) & (f.alpha == 0.1)
                                        & (f.latency_ms == 200)
                                        & (f.distance_lo_m == 52.5)].index),
               r"no run for n_collaborators=2 alpha=0\.1 latency_ms=200 distance_m=\[52\.5, "
               r"105\) .*add a row 'RUN,2,0\.1,200,52\.5,105'$"),
    "a duplicate": (lambda f: pd.concat([f, f.iloc[[3]]]),
                    r"runs runs/n1_d0-52\.5_a1_t0 and runs/n1_d0-52\.5_a1_t0 are both for "
                    r"n_collaborators=1 alpha=1 latency_ms=0 distance_m=\[0, 52\.5\)"),
    "beyond the reach": (lambda f: f.assign(distance_hi_m=f.distance_hi_m.replace(105, 120)),
                         r"distance_hi_m=120 is beyond com_range_m=105; import with "
                         r"com_range_m=120$"),
    "two egos": (lambda f: pd.concat([f.iloc[[0]], f]),
                 r"runs runs/ego_only and runs/ego_only are both of the ego alone "
                 r"\(n_collaborators=0\): keep one$"),
    "a bad value": (lambda f: f.assign(alpha=f.alpha.replace(0.1, 1.5)),
                    r"run runs/n1_d0-52\.5_a0\.1_t0: alpha=1\.5 is outside \[0, 1\]$"),
    "half a bin": (lambda f: f.drop(columns="distance_hi_m"),
                   r"distance bins need both columns \['distance_lo_m', 'distance_hi_m'\]$"),
    "not a number": (lambda f: f.assign(latency_ms=f.latency_ms.astype(str).replace("200", "2OO")),
                     r"latency_ms='2OO' is not a number$"),
}


@pytest.mark.parametrize("gap", list(GAPS))
def test_each_gap_is_one_line_naming_it(tmp_path, gap, monkeypatch):
    """Every gap is found before any run is read, in one line that names it and the row
    that fills it."""
    edit, pattern = GAPS[gap]
    path = _manifest(tmp_path, edit)
    read = []
    monkeypatch.setattr(opencood, "read_eval_yaml", lambda p: read.append(p))
    with pytest.raises(TableError, match=pattern) as e:
        opencood.import_runs(path, com_range_m=105.0)
    assert "\n" not in str(e.value) and str(e.value).startswith(str(path))
    assert not read  # nothing was read


def test_the_cli_says_a_gap_in_one_line(tmp_path, capsys):
    path = _manifest(tmp_path, GAPS["no alpha 0"][0])
    assert opencood.main([str(path), "--out", str(tmp_path / "t"), "--com-range-m", "105"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "alpha=0" in err[0]


def test_unbinned_runs_say_what_the_table_lacks(tmp_path):
    """Runs without distance bins, drawn within OpenCOOD's 70 m: the table works, and two
    notes say it has no distance axis and how far it reaches (and the key that extends it)."""
    notes = []
    t = opencood.import_runs(FIXTURE / "manifest.csv", log=notes.append)
    assert len(notes) == 2 and all("\n" not in n for n in notes)
    assert "no distance axis" in notes[0] and "distance_lo_m, distance_hi_m" in notes[0]
    assert "reaches 70 m" in notes[1] and "collaborator_range=70" in notes[1]
    assert f"com_range_m={units.COLLABORATOR_RANGE_M:g}" in notes[1]
    assert t.distance_range_m == (0.0, 70.0) and len(t.cells.distance_m) == 1


def test_the_worked_example(tmp_path):
    """The README's example: runs binned by distance over 105 m, runs at alpha 0 naming the
    ego-alone run; no notes; the table carries the distance axis."""
    notes = []
    t = opencood.import_runs(EXAMPLE / "manifest.csv", out_dir=tmp_path / "t",
                             com_range_m=units.COLLABORATOR_RANGE_M, log=notes.append)
    assert notes == []
    assert t.join_rule == "uniform" and t.provenance["distance_binned"] is True
    assert t.distance_range_m == (0.0, 105.0) and t.alpha_range == (0.0, 1.0)
    np.testing.assert_array_equal(t.cells.distance_m, [26.25, 78.75])
    assert t.metrics == ("ap50", "ap70")
    f = t.frame
    ego = float(f[f.role == "baseline"].ap50.iloc[0])

    def ap(d, a=1.0, lat=0.0, n=1):
        return t.predict(fused=np.ones((1, n), bool), alpha=np.full((1, n), a),
                         latency_ms=np.full((1, n), lat), distance_m=np.full((1, n), d))[0][0]

    # a grid point is its run; between the bin centres, linear; alpha 0 is the ego alone
    run = f[(f.role == "probe") & (f.n_collaborators == 1) & (f.distance_lo_m == 0)
            & (f.alpha == 1) & (f.latency_ms == 0)].ap50.iloc[0]
    assert ap(26.25) == pytest.approx(run)
    assert ap(52.5) == pytest.approx(0.5 * (ap(26.25) + ap(78.75)))
    assert ap(10.0) > ap(100.0)  # nearer helps more
    assert ap(30.0, a=0.0) == pytest.approx(ego)
    # two collaborators are read at their mean distance
    two = t.predict(fused=np.ones((1, 2), bool), alpha=np.ones((1, 2)),
                    latency_ms=np.zeros((1, 2)), distance_m=np.array([[10.0, 60.0]]))[0][0]
    assert two == pytest.approx(ap(35.0, n=2))
    assert t.provenance["join_mae"] is None  # nothing to validate against
    # the sweep's codec reads the table's budgets from 0 to 1
    from scjax import delivery

    delivery.Codec.from_arrays(*t.alpha_used_curve)
    assert ap_table.load(tmp_path / "t").frame.equals(f)


def test_the_example_through_the_cli(tmp_path, capsys):
    assert opencood.main([str(EXAMPLE / "manifest.csv"), "--out", str(tmp_path / "t"),
                          "--com-range-m", "105"]) == 0
    out = capsys.readouterr()
    assert out.err == "" and "distance bins 2 over [0, 105] m" in out.out


def test_the_sweep_names_the_key_that_extends_an_imports_reach(tmp_path, capsys):
    """A sweep whose collaborators reach beyond an imported table stops before any work,
    in one line naming both ways out: the sweep's range, or the import's com_range_m."""
    from scjax.sweep import cli

    opencood.import_runs(FIXTURE / "manifest.csv", out_dir=tmp_path / "t", log=lambda m: None)
    assert cli.main(["geometries=60", f"ap_table={tmp_path / 't'}", "--sweep", "point",
                     "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "collaborator_range=105 (m): beyond the AP table" in err[0]
    assert "set collaborator_range=70" in err[0] and "com_range_m=105" in err[0]
    assert not (tmp_path / "out").exists()
