"""Worker processes (cnvae_suite.parallel): they end when their parent dies, however it dies."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from cnvae_suite.errors import CnvaeError
from cnvae_suite.parallel import check_executor, make_executor

TESTS_DIR = Path(__file__).resolve().parent
REPO_ROOT = TESTS_DIR.parent
ENV = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO_ROOT), str(TESTS_DIR), os.environ.get("PYTHONPATH", "")]))

# The parent: runs two slow trials in two pool workers; each worker announces its pid first.
TRIALS_RUN = textwrap.dedent(
    """
    import sys
    import trial_fns
    from cnvae_suite.bench.engine.store import TrialStore
    from cnvae_suite.bench.engine.manifest import make_manifest
    from cnvae_suite.bench.engine.runner import run_trials

    if __name__ == "__main__":
        manifest = make_manifest([("positioning", "known", "mustard_bottle", "mustard_bottle", 2)], 0,
                                 trial_fns.uniform_offset)
        run_trials("cnvae", manifest, trial_fns.slow_trial, TrialStore(sys.argv[2]), workers=2,
                   worker_init=trial_fns.announce_pid, init_args=(sys.argv[1],), progress=False)
    """
)

# The parent: starts a child that relies on the watchdog thread alone (no PDEATHSIG).
WATCHDOG_RUN = textwrap.dedent(
    """
    import subprocess, sys, time
    child = (
        "import os, sys, time; from cnvae_suite.parallel import start_parent_watchdog; "
        "start_parent_watchdog(os.getppid(), poll_s=0.1); "
        "open(os.path.join(sys.argv[1], str(os.getpid())), 'w').close(); time.sleep(60)"
    )
    subprocess.Popen([sys.executable, "-c", child, sys.argv[1]])
    time.sleep(60)
    """
)


def alive(pid: int) -> bool:
    """Whether `pid` runs (a zombie waiting to be reaped counts as gone)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")


def announced_pids(folder: Path, n: int, run: subprocess.Popen, timeout_s: float = 60) -> list[int]:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline and run.poll() is None:
        pids = [int(p.name) for p in folder.iterdir()]
        if len(pids) >= n:
            return pids
        time.sleep(0.05)
    raise AssertionError(f"the workers did not start (parent exit status {run.poll()})")


def kill_and_watch(run: subprocess.Popen, pids: list[int], within_s: float = 5.0) -> list[int]:
    """SIGKILL the parent; the pids still running `within_s` later (which are then killed)."""
    run.send_signal(signal.SIGKILL)
    run.wait()
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline and any(alive(pid) for pid in pids):
        time.sleep(0.05)
    survivors = [pid for pid in pids if alive(pid)]
    for pid in survivors:  # never leave them behind, even when the test fails
        os.kill(pid, signal.SIGKILL)
    return survivors


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_pool_workers_end_when_their_parent_is_killed(tmp_path):
    pid_dir = tmp_path / "pids"
    pid_dir.mkdir()
    run = subprocess.Popen([sys.executable, "-c", TRIALS_RUN, str(pid_dir), str(tmp_path / "r.jsonl")], env=ENV)
    pids = announced_pids(pid_dir, 2, run)
    time.sleep(0.3)  # the trials are running
    assert kill_and_watch(run, pids) == []


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_the_watchdog_alone_ends_an_orphan(tmp_path):
    run = subprocess.Popen([sys.executable, "-c", WATCHDOG_RUN, str(tmp_path)], env=ENV)
    pids = announced_pids(tmp_path, 1, run)
    assert kill_and_watch(run, pids, within_s=3.0) == []


def test_the_process_pool_runs_calls_after_its_workers_initializer():
    with make_executor("process", 2, initializer=os.getpid) as pool:
        assert list(pool.map(abs, [-1, 2, -3])) == [1, 2, 3]


def test_an_unknown_executor_names_the_value_and_the_allowed_ones():
    with pytest.raises(CnvaeError, match=r"executor is 'dask'; expected one of process, ray"):
        check_executor("dask")
    with pytest.raises(CnvaeError, match="needs executor 'ray'"):
        check_executor("process", ray_address="ray://head:10001")


def test_a_missing_ray_is_a_one_line_error(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now raises ImportError
    with pytest.raises(CnvaeError) as info:
        check_executor("ray")
    assert str(info.value) == "executor 'ray' needs Ray: pip install 'cnvae-suite[ray]'"
