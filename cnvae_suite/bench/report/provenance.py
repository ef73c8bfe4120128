"""What produced a result: command line, git commit, package versions, time (every sidecar's header)."""
from __future__ import annotations

import datetime as dt
import importlib.metadata
import os
import platform
import shlex
import subprocess
from pathlib import Path
from typing import Any, Mapping, Sequence

from cnvae_suite.runtime import mujoco_warning_record, numpy_blas, torch_cpu_capability

VERSIONED_PACKAGES = ("cnvae-suite", "numpy", "pandas", "torch", "mujoco", "robosuite")
# The checkout this package lives in: cnvae_suite/bench/report/provenance.py -> four levels up.
REPO_ROOT = Path(__file__).resolve().parents[3]


def run_metadata(command: Sequence[str], extra: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """What produced a result: command line, git commit (+ dirty flag), package versions, UTC time.

    The commit is "unknown" (and dirty None) when the package is not inside its git checkout.
    Versions are None for packages that are not installed. `extra` entries are added last. Where trials of
    this command raised MuJoCo warnings, ``mujoco_warnings`` names them: method -> trial id -> count.
    """
    commit, dirty = _git_state(REPO_ROOT)
    versions = {"python": platform.python_version()}
    for package in VERSIONED_PACKAGES:
        try:
            versions[package] = importlib.metadata.version(package)
        except importlib.metadata.PackageNotFoundError:
            versions[package] = None
    return {
        "command": [str(part) for part in command],
        "command_line": shlex.join(str(part) for part in command),
        "git_commit": commit,
        "git_dirty": dirty,
        "versions": versions,
        "platform": platform.platform(),
        "torch_cpu_capability": torch_cpu_capability(),
        "numpy_blas": numpy_blas(),
        "utc_time": utc_now(),
        **({"mujoco_warnings": warned} if (warned := mujoco_warning_record()) else {}),
        **dict(extra or {}),
    }


def path_from(path: str | Path, folder: str | Path | None) -> str:
    """`path` as a table names it: relative to `folder` (the results folder it is written to), with forward
    slashes, so the same run in another folder writes the same table. Where the two share no folder but
    the root (or no folder is given), the file's own folder and name (e.g. ``cnvae/checkpoint.pt``)."""
    target = Path(path).resolve()
    if folder is not None:
        start = Path(folder).resolve()
        if os.path.commonpath([target, start]) != target.anchor:
            return Path(os.path.relpath(target, start)).as_posix()
    return f"{target.parent.name}/{target.name}" if target.parent.name else target.name


def fresh_run(run_dir: str | Path) -> bool:
    """Whether `run_dir` is missing or empty, so a command starting there does every stage itself.

    Sidecars record it beside wall_time_s: a resumed or repeated run times only the work it did on
    top of what the folder held (a finished checkpoint costs nothing), not the cost of the run.
    """
    run_dir = Path(run_dir)
    return not run_dir.is_dir() or not any(run_dir.iterdir())


def wall_time_record(timings: Mapping[str, float], fresh: bool) -> dict[str, Any]:
    """A sidecar's stage times (seconds, 0.1 s) and whether they cover a whole run (see fresh_run)."""
    return {"wall_time_s": {k: round(v, 1) for k, v in timings.items()}, "fresh_run": bool(fresh)}


def utc_now() -> str:
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")


def _git_state(repo: Path) -> tuple[str, bool | None]:
    """(HEAD commit, whether tracked files differ from it) of `repo`, or ("unknown", None)."""
    def git(*args: str) -> str | None:
        try:
            done = subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=20)
        except (OSError, subprocess.TimeoutExpired):
            return None
        return done.stdout.strip() if done.returncode == 0 else None

    top = git("rev-parse", "--show-toplevel")
    # An installed copy may sit inside some other repository; its commit would say nothing about us.
    if top is None or Path(top).resolve() != repo:
        return "unknown", None
    commit = git("rev-parse", "HEAD")
    if commit is None:  # a checkout with no commit yet
        return "unknown", None
    # Code, not outputs: the run being recorded rewrites results/ itself.
    status = git("status", "--porcelain", "--untracked-files=no", "--", ".", ":(exclude)results")
    return commit, None if status is None else bool(status)
