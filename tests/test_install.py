"""The package as a user installs it: an sdist is built from a copy of the source, installed
(not editable) into a fresh directory, and run from a directory that holds no source.

Built-in sweeps come from the repository's top-level ``sweeps/``, shipped as the package
data ``scjax/sweeps/`` (``pyproject.toml``); without them an installed package could not run
its main job (``--sweep=point: no such sweep``)."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TINY = ["n_cavs=1", "geometries=10", "coverage_samples=32", "bootstrap=10"]


def test_the_package_list_matches_the_source_tree():
    """``pyproject.toml`` lists its packages (one lives outside scjax/); none may be missed."""
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    tree = {
        ".".join(d.relative_to(ROOT).parts)
        for d in [ROOT / "scjax", *(ROOT / "scjax").rglob("*")]
        if d.is_dir() and d.name != "__pycache__"
        and any(f.is_file() and f.suffix != ".pyc" for f in d.iterdir())
    }
    assert listed == tree | {"scjax.sweeps"}
    assert cfg["package-dir"] == {"scjax.sweeps": "sweeps"}
    assert cfg["package-data"]["scjax.sweeps"] == ["*.toml"]
    assert sorted(p.name for p in (ROOT / "sweeps").glob("*.toml"))


def _copy_source(dst: Path) -> Path:
    src = dst / "src"
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, src / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")
    shutil.copytree(ROOT / "scjax", src / "scjax", ignore=ignore)
    shutil.copytree(ROOT / "sweeps", src / "sweeps", ignore=ignore)
    return src


def _run(args, *, cwd, env, timeout=300):
    return subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=timeout)


def test_an_installed_package_runs_its_sweeps_from_anywhere(tmp_path):
    src = _copy_source(tmp_path)
    dist = tmp_path / "dist"
    site = tmp_path / "site"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    build = _run([sys.executable, "-c", "import setuptools.build_meta as b, sys; "
                  f"print(b.build_sdist({str(dist)!r}))"], cwd=src, env=env)
    assert build.returncode == 0, build.stderr[-3000:]
    sdist = dist / build.stdout.strip().splitlines()[-1]
    install = _run([sys.executable, "-m", "pip", "install", "--quiet", "--no-deps",
                    "--disable-pip-version-check", "--target", str(site), str(sdist)],
                   cwd=tmp_path, env=env)
    assert install.returncode == 0, install.stderr[-3000:]
    assert sorted(p.name for p in (site / "scjax" / "sweeps").glob("*.toml")) == sorted(
        p.name for p in (ROOT / "sweeps").glob("*.toml"))
    shutil.rmtree(src)  # nothing of the source tree is left to fall back on

    env["PYTHONPATH"] = str(site)  # ahead of any editable install of the checkout
    where = _run([sys.executable, "-c", "import scjax, scjax.sweep.files as f; "
                  "print(scjax.__file__); print(f.sweeps_dir())"], cwd=elsewhere, env=env)
    assert where.returncode == 0, where.stderr[-3000:]
    package, sweeps = where.stdout.split()
    assert Path(package).is_relative_to(site) and Path(sweeps) == site / "scjax" / "sweeps"

    helped = _run([sys.executable, "-m", "scjax.sweep", "--help"], cwd=elsewhere, env=env)
    assert helped.returncode == 0, helped.stderr[-3000:]
    assert "built-in sweeps (--sweep NAME):" in helped.stdout
    for name in ("default", "point", "thresholds", "min_bandwidth", "table1", "table2"):
        assert f"\n  {name} " in helped.stdout, name

    proc = _run([sys.executable, "-m", "scjax.sweep", "power=4,8", *TINY, "--out", "o"],
                cwd=elsewhere, env=env)
    assert proc.returncode == 0, proc.stderr[-3000:]
    out = elsewhere / "o"
    assert proc.stdout == (out / "table2.md").read_text() + "\n"  # stdout: the table alone
    assert proc.stderr.strip().splitlines()[-1].startswith("scjax.sweep: sweep 'point'")
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["sweep"] == "point" and cfg["source"] == "sweeps/point.toml"
