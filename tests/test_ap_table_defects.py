"""A defective table is refused on load with one line naming the file and the defect (the
cell, by role, n_collaborators, distance bin, alpha, latency and column, where there is
one), never a traceback from deep inside or a message about something else."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from ap_synthetic import PROV, mitigated_frame

from scjax import ap_table
from scjax.errors import TableError


def _cell(f, role="probe", n=2, lo=20.0, a=0.4, t=100.0):
    m = (f.role == role) & (f.n_collaborators == n) & (f.latency_ms == t) & (f.alpha == a)
    if role == "probe":
        m &= f.distance_lo_m == lo
    assert m.sum() == 1
    return m


def _set(col, value, **where):
    def mutate(f):
        f[col] = f[col].astype(object) if isinstance(value, str) else f[col]
        f.loc[_cell(f, **where), col] = value
        return f
    return mutate


def _drop(**where):
    return lambda f: f[~_cell(f, **where)]


def _dup(**where):
    return lambda f: f.iloc[list(range(len(f))) + [int(np.flatnonzero(_cell(f, **where))[0])]]


PROBE = re.escape("role=probe n_collaborators=2 distance_m=[20, 40) alpha=0.4 latency_ms=100")
BASE3 = dict(role="baseline", n=3, a=1.0, t=0.0)
DEFECTS = {
    "nan probe cell": (_set("ap70", np.nan), f"cell {PROBE}: ap70 is NaN"),
    "nan baseline cell": (_set("ap50", np.nan, **BASE3),
                          "cell role=baseline n_collaborators=3 alpha=1 latency_ms=0: ap50 is NaN"),
    "nan uniform cell": (_set("ap50", np.nan, role="uniform", n=4, a=0.1, t=500.0),
                         "cell role=uniform n_collaborators=4 alpha=0.1 latency_ms=500: "
                         "ap50 is NaN"),
    "ap above 1": (_set("ap50", 1.3), f"cell {PROBE}: ap50=1.3 is outside \\[0, 1\\]"),
    "alpha above 1": (_set("alpha", 1.5), "alpha=1.5 is outside \\[0, 1\\]"),
    "negative age": (_set("latency_ms", -5.0), "latency_ms=-5 is not a finite age >= 0"),
    "five collaborators": (_set("n_collaborators", 5), "n_collaborators=5 is not an integer"),
    "empty distance bin": (_set("distance_hi_m", 20.0),
                           "distance_lo_m=\\[20, 20\\) is not a distance bin"),
    "not a number": (_set("alpha", "abc"),
                     "column alpha is not a number in data row \\d+ \\('abc'\\)"),
    "unknown role": (_set("role", "probes"), "unknown role 'probes' in data row \\d+"),
    "hole": (_drop(), f"no row for the cell {PROBE} \\(the probe cells must cover"),
    "duplicate": (_dup(), f"two rows for the cell {PROBE}$"),
    "uniform off the grid": (_set("alpha", 0.5, role="uniform", n=2, a=0.4, t=100.0),
                             "role=uniform n_collaborators=2 alpha=0.5 latency_ms=100: alpha=0.5 "
                             "is not on the probe cells' grid"),
    "no ego-alone baseline": (_drop(role="baseline", n=0, a=1.0, t=0.0),
                              "missing the n_collaborators=0 baseline row"),
    "missing baseline row": (_drop(**BASE3), "mitigated_count rule needs the clean baseline row "
                                             "n_collaborators=3"),
}


@pytest.mark.parametrize("name", list(DEFECTS))
def test_defect_is_one_precise_line(tmp_path, name):
    mutate, message = DEFECTS[name]
    frame = mutate(mitigated_frame())
    ap_table.write(frame, PROV, tmp_path / "t")
    with pytest.raises(TableError, match=message) as e:
        ap_table.load(tmp_path / "t")
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(str(tmp_path / "t" / "table.csv"))
    assert "missing baseline rows" not in msg
    with pytest.raises(TableError, match=message):  # the same in memory
        ap_table.from_frame(frame, PROV)


def test_a_nan_written_as_an_empty_field(tmp_path):
    """A cell left empty in table.csv (how a NaN is written) is named as NaN."""
    ap_table.write(mitigated_frame(), PROV, tmp_path / "t")
    csv = tmp_path / "t" / "table.csv"
    lines = csv.read_text().splitlines()
    head = lines[0].split(",")
    i = next(j for j, line in enumerate(lines) if line.startswith("baseline,2,"))
    cells = lines[i].split(",")
    cells[head.index("ap70")] = ""
    lines[i] = ",".join(cells)
    csv.write_text("\n".join(lines) + "\n")
    prov = json.loads((tmp_path / "t" / "provenance.json").read_text())
    prov["sha256"] = ap_table.sha256_of(csv)
    (tmp_path / "t" / "provenance.json").write_text(json.dumps(prov))
    with pytest.raises(TableError, match="cell role=baseline n_collaborators=2 alpha=1 "
                                         "latency_ms=0: ap70 is NaN$"):
        ap_table.load(tmp_path / "t")


@pytest.mark.parametrize("content,message", [
    (b"\xff\xfe\x00garbage", "not valid JSON"),
    (b"[1, 2]", "not a JSON object"),
])
def test_bad_provenance_is_one_line(tmp_path, content, message):
    ap_table.write(mitigated_frame(), PROV, tmp_path / "t")
    (tmp_path / "t" / "provenance.json").write_bytes(content)
    with pytest.raises(TableError, match=message) as e:
        ap_table.load(tmp_path / "t")
    assert "\n" not in str(e.value)


def test_binary_table_is_one_line(tmp_path):
    ap_table.write(mitigated_frame(), PROV, tmp_path / "t")
    csv = tmp_path / "t" / "table.csv"
    csv.write_bytes(b"\x00\xff\xfe\x81" * 64)
    prov = json.loads((tmp_path / "t" / "provenance.json").read_text())
    prov["sha256"] = ap_table.sha256_of(csv)
    (tmp_path / "t" / "provenance.json").write_text(json.dumps(prov))
    with pytest.raises(TableError) as e:
        ap_table.load(tmp_path / "t")
    assert "\n" not in str(e.value) and str(csv) in str(e.value)
