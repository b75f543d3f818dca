"""The package as a user installs it: build the wheel, unpack it outside the source tree, and
run the command line from there (presets as package data, no file of the checkout used).

The wheel is built from a copy of the files it is made of (pyproject.toml, README.md,
vbi_bayes/), so the build leaves no build/ or .egg-info in the checkout and no stale file of
an earlier build/ can slip into the wheel.
"""

from __future__ import annotations

import importlib.util
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

pytestmark = pytest.mark.slow  # the demo compiles every numba kernel anew (no cache): ~1 min

#: Runs ``vbi-bayes ARGS`` from the unpacked wheel and first prints where vbi_bayes came from.
RUN_CLI = (
    "import sys, vbi_bayes; print(vbi_bayes.__file__, flush=True)\n"
    "from vbi_bayes.cli import main\n"
    "sys.exit(main(sys.argv[1:]))\n"
)


def _build_wheel(out: Path, work: Path) -> Path:
    source = work / "source"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(ROOT / name, source / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc")  # numba's caches are in there too
    shutil.copytree(ROOT / "vbi_bayes", source / "vbi_bayes", ignore=ignore)
    cmd = [sys.executable, "-m", "pip", "wheel", "--no-deps", "-w", str(out)]
    if importlib.util.find_spec("setuptools") is not None:
        cmd += ["--no-build-isolation", "--no-index"]  # this environment's setuptools, offline
    # else pip gets pyproject's build-system (setuptools, wheel) into an isolated environment
    result = subprocess.run([*cmd, str(source)], capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    (wheel,) = out.glob("vbi_bayes-*.whl")
    return wheel


@pytest.fixture(scope="module")
def installed(tmp_path_factory) -> Path:
    """The wheel, unpacked: the folder a user's site-packages would hold."""
    work = tmp_path_factory.mktemp("wheel")
    wheel = _build_wheel(work / "dist", work)
    site = work / "site"
    with zipfile.ZipFile(wheel) as zf:
        names = zf.namelist()
        zf.extractall(site)
    assert "vbi_bayes/presets/paper2021.toml" in names
    assert "vbi_bayes/presets/damage_example.toml" in names
    assert not any(n.startswith(("tests/", "benchmarks/", "models/")) for n in names)
    return site


def _run(site: Path, cwd: Path, *args: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(site), "MPLBACKEND": "Agg"}
    result = subprocess.run([sys.executable, "-c", RUN_CLI, *args], capture_output=True,
                            text=True, cwd=cwd, env=env, timeout=600)  # fmt: skip
    assert result.returncode == 0, f"{args}: exit {result.returncode}\n{result.stderr[-3000:]}"
    where = Path(result.stdout.splitlines()[0])
    assert where.is_relative_to(site), f"vbi_bayes imported from {where}, not the wheel"
    assert not where.is_relative_to(ROOT)
    return result


def test_the_wheel_has_its_version_and_presets(installed, tmp_path):
    from vbi_bayes.version import __version__

    out = _run(installed, tmp_path, "--version").stdout
    assert out.splitlines()[-1] == f"vbi-bayes {__version__}"
    meta = (installed / f"vbi_bayes-{__version__}.dist-info" / "METADATA").read_text()
    assert f"\nVersion: {__version__}\n" in meta


def test_simulate_a_preset_from_the_wheel(installed, tmp_path):
    _run(installed, tmp_path, "simulate", "paper2021", "-o", "x.nc")
    assert (tmp_path / "x.nc").stat().st_size > 0


def test_demo_from_the_wheel(installed, tmp_path):
    _run(installed, tmp_path, "demo", "--steps", "200", "-o", "demo", "--no-progress")
    for name in ("data.nc", "simulation.png", "posterior.nc", "report/index.html"):
        assert (tmp_path / "demo" / name).is_file(), name
