"""The smoke benchmark and a test subset on several Pythons, each with the torch build pip resolves there.

Usage: python benchmarks/python_matrix.py [--pythons ~/.pyenv/versions/3.11.7/bin/python,...]
           [--work /tmp/python_matrix] [--out matrix.json] [--keep]

The wheel is built once from a copy of the sources; for each interpreter: a fresh virtual environment
in WORK, ``pip install WHEEL[test]`` (pip picks the torch build: a CPU build where one is on disk for that Python, else the registry's
default, the CUDA build, several GB each), then from a folder outside the checkout the smoke benchmark and
the tests that cover what differs between Pythons and torch builds (the EGL-then-optimizers crash,
precision and device, packaging, BLAS-free algebra, shaped reward). Prints one line per Python
(torch build, seconds per part, pass/fail) and writes them as JSON. Not part of CI: the installs
download gigabytes; CI runs Python 3.11 with the CPU build, and the same tests.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

CHECKOUT = Path(__file__).resolve().parents[1]
TESTS = ("tests/test_render_then_optimizers.py", "tests/test_compute.py", "tests/test_portable_linalg.py",
         "tests/test_shaped_reward.py", "tests/test_layout.py")
TORCH_PROBE = "import torch; print(torch.__version__, torch.version.cuda or 'cpu')"


def timed(command: list[str], cwd: Path, env: dict[str, str]) -> tuple[float, int, str]:
    """(seconds, exit code, last lines of output) of one command."""
    started = time.perf_counter()
    done = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True)
    tail = "\n".join((done.stdout + done.stderr).strip().splitlines()[-3:])
    return round(time.perf_counter() - started, 1), done.returncode, tail


def build_wheel(work: Path) -> Path:
    """The project's wheel, built from a copy of the sources (no build/ folder left in the checkout)."""
    source, dist = work / "source", work / "dist"
    shutil.rmtree(source, ignore_errors=True)
    shutil.rmtree(dist, ignore_errors=True)
    source.mkdir(parents=True)
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(CHECKOUT / name, source / name)
    shutil.copytree(CHECKOUT / "cnvae_suite", source / "cnvae_suite", ignore=shutil.ignore_patterns("__pycache__"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "-q", "--no-deps", "--no-build-isolation", "-w", str(dist), str(source)],
                   check=True)
    return next(dist.glob("cnvae_suite-*.whl"))


def one_python(python: str, work: Path, wheel: Path) -> dict:
    """Install into a fresh venv for `python`, then run the smoke benchmark and the test subset outside the checkout."""
    version = subprocess.run([python, "-c", "import platform; print(platform.python_version())"], capture_output=True,
                             text=True, check=True).stdout.strip()
    venv, outside = work / f"venv{version}", work / f"run{version}"
    shutil.rmtree(venv, ignore_errors=True)
    shutil.rmtree(outside, ignore_errors=True)
    outside.mkdir(parents=True)
    subprocess.run([python, "-m", "venv", str(venv)], check=True)
    bin_dir = venv / "bin"
    env = {**os.environ, "PATH": f"{bin_dir}{os.pathsep}{os.environ['PATH']}", "MUJOCO_GL": "egl"}
    record: dict = {"python": version}
    record["install_s"], code, tail = timed([str(bin_dir / "pip"), "install", "-q", f"{wheel}[test]"], outside, env)
    if code:
        return {**record, "passed": False, "failure": f"install: {tail}"}
    record["torch"] = subprocess.run([str(bin_dir / "python"), "-c", TORCH_PROBE], capture_output=True, text=True,
                                     env=env).stdout.strip()
    record["smoke_s"], smoke_code, smoke_tail = timed(
        [str(bin_dir / "cnvae-suite"), "benchmark", "--profile", "smoke", "--runs-dir", str(outside / "runs"), "--no-progress"],
        outside, env)
    for name in TESTS:
        shutil.copy2(CHECKOUT / name, outside / Path(name).name)
    for helper in ("conftest.py", "synthetic_data.py"):
        shutil.copy2(CHECKOUT / "tests" / helper, outside / helper)
    record["tests_s"], tests_code, tests_tail = timed(
        [str(bin_dir / "python"), "-m", "pytest", "-q", "-p", "no:cacheprovider", *(Path(n).name for n in TESTS)], outside, env)
    record.update(smoke_rc=smoke_code, tests_rc=tests_code, tests_summary=tests_tail.splitlines()[-1] if tests_tail else "",
                  passed=smoke_code == 0 and tests_code == 0)
    if smoke_code:
        record["failure"] = f"smoke: {smoke_tail}"
    return record


def main() -> int:
    default = ",".join(str(p) for p in sorted(Path.home().glob(".pyenv/versions/3.1[1-3]*/bin/python")))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pythons", default=default, help="comma-separated interpreters (default: pyenv's 3.11-3.13)")
    parser.add_argument("--work", type=Path, default=Path("/tmp/python_matrix"))
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--keep", action="store_true", help="keep the virtual environments (several GB each)")
    args = parser.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    records, wheel = [], build_wheel(args.work)
    for python in [p for p in args.pythons.split(",") if p]:
        record = one_python(python, args.work, wheel)
        records.append(record)
        print(f"Python {record['python']}: torch {record.get('torch', '?')}, install {record.get('install_s')} s, "
              f"smoke {record.get('smoke_s')} s, tests {record.get('tests_s')} s ({record.get('tests_summary', '')}): "
              f"{'pass' if record['passed'] else 'FAIL ' + record.get('failure', '')}", flush=True)
        if not args.keep:
            shutil.rmtree(args.work / f"venv{record['python']}", ignore_errors=True)
    if args.out:
        args.out.write_text(json.dumps(records, indent=2) + "\n")
    return 0 if all(r["passed"] for r in records) else 1


if __name__ == "__main__":
    sys.exit(main())
