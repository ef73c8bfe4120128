"""The wheel a user installs holds the whole package and runs from outside the checkout.

The editable install the other tests use finds every module in the checkout, so a package left out
of the wheel (bench/engine, bench/report and bench/experiments once were) shows only here: build the
wheel, install it into a fresh virtual environment in a temporary folder (the project's
dependencies come from the interpreter's own site-packages, so nothing is downloaded), and run the
command line, every task and the smoke benchmark from a folder outside the repository.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

import cnvae_suite
from cnvae_suite.envs.factory import ENV_NAMES

CHECKOUT = Path(cnvae_suite.__file__).resolve().parents[1]
SHIPPED_SUFFIXES = {".py", ".toml", ".json", ".txt"}
MAKE_EVERY_TASK = (
    "import robosuite, cnvae_suite, sys\n"
    "for name in sys.argv[1:]:\n"
    "    env = robosuite.make(name, object='tomato_soup_can', use_camera_obs=False)\n"
    "    env.reset(); env.close(); print('made', name)\n"
)


def checkout_package_files() -> set[str]:
    """Paths (relative to the checkout) of the package's modules and data files."""
    package = CHECKOUT / "cnvae_suite"
    return {str(p.relative_to(CHECKOUT)) for p in package.rglob("*")
            if p.is_file() and p.suffix in SHIPPED_SUFFIXES and "__pycache__" not in p.parts}


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel, built from a copy of the sources (setuptools' build/ folder would keep stale modules in the checkout)."""
    source, out = tmp_path_factory.mktemp("source"), tmp_path_factory.mktemp("dist")
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(CHECKOUT / name, source / name)
    shutil.copytree(CHECKOUT / "cnvae_suite", source / "cnvae_suite", ignore=shutil.ignore_patterns("__pycache__"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(out),
                    str(source)], check=True, capture_output=True, text=True)
    (found,) = out.glob("cnvae_suite-*.whl")
    return found


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    """A virtual environment (its bin/) with the wheel installed, the dependencies seen from this interpreter."""
    venv = tmp_path_factory.mktemp("venv")
    subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
    subprocess.run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "--no-deps", str(wheel)],
                   check=True, capture_output=True, text=True)
    return venv / "bin"


def run_outside(bin_dir: Path, args: list[str], cwd: Path, timeout: int = 900) -> subprocess.CompletedProcess:
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ.get('PATH', '')}"}
    env.pop("PYTHONPATH", None)
    return subprocess.run(args, cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


def test_the_wheel_holds_every_module_and_data_file_of_the_package(wheel):
    with zipfile.ZipFile(wheel) as archive:
        shipped = {name for name in archive.namelist() if not name.split("/")[0].endswith(".dist-info")}
    missing = sorted(checkout_package_files() - shipped)
    assert not missing, f"the wheel lacks {missing}"


def test_the_installed_wheel_runs_every_task_and_the_smoke_benchmark_outside_the_checkout(installed, tmp_path):
    where = run_outside(installed, ["python", "-c", "import cnvae_suite; print(cnvae_suite.__file__)"], tmp_path)
    assert where.returncode == 0, where.stderr
    assert Path(where.stdout.strip()).is_relative_to(installed.parent), f"imported the checkout: {where.stdout}"
    help_text = run_outside(installed, ["cnvae-suite", "--help"], tmp_path)
    assert help_text.returncode == 0 and "benchmark" in help_text.stdout, help_text.stderr
    made = run_outside(installed, ["python", "-c", MAKE_EVERY_TASK, *ENV_NAMES], tmp_path)
    assert made.returncode == 0, made.stderr[-2000:]
    assert [line for line in made.stdout.splitlines() if line.startswith("made ")] == [f"made {n}" for n in ENV_NAMES]
    smoke = run_outside(installed, ["cnvae-suite", "benchmark", "--profile", "smoke", "--runs-dir", str(tmp_path / "runs"),
                                    "--no-progress"], tmp_path)
    assert smoke.returncode == 0, smoke.stderr[-3000:]
    results = tmp_path / "runs" / "smoke" / "results"
    assert {"table1_correlation.md", "table2_positioning.md", "table3_grasping.md"} <= {p.name for p in results.iterdir()}
    sidecar = json.loads((results / "table2_positioning.json").read_text())
    assert sidecar["compute"]["device"] in ("cpu", "cuda") and sidecar["compute"]["precision"] in ("fp32", "bf16")
    assert sidecar["numpy_blas"]["library"] is not None
