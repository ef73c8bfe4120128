"""A test hook that kills a run at a named point, as `kill -9` would (tests/test_pipeline.py).

With CNVAE_KILL_AT="<point>" (or "<point>:<n>", the n-th time this process reaches it), the
process that reaches ``kill_point(point)`` sends SIGKILL to the run's main process (CNVAE_KILL_PID,
which the CLI sets when CNVAE_KILL_AT is given; else itself) and then to itself. Worker processes
then end with their parent (parallel.arm_parent_death). Unset, a kill point costs a dict lookup.

Points: "collect" (an episode shard written), "train" (an epoch's checkpoint written), "table1"
(Table I computed, its figures written), "trials" (a trial row appended), "tables" (one table
written, the others not yet), "media" (the error plot written, the videos not yet).
"""
from __future__ import annotations

import os
import signal

KILL_AT_VAR = "CNVAE_KILL_AT"
KILL_PID_VAR = "CNVAE_KILL_PID"
POINTS = ("collect", "train", "table1", "trials", "tables", "media")
_reached: dict[str, int] = {}


def arm_for_this_run() -> None:
    """Make this process the one a kill point kills (the CLI calls it when CNVAE_KILL_AT is set)."""
    if os.environ.get(KILL_AT_VAR):
        os.environ[KILL_PID_VAR] = str(os.getpid())


def kill_point(point: str) -> None:
    """SIGKILL the run here if CNVAE_KILL_AT names this point (and this is its n-th visit)."""
    wanted = os.environ.get(KILL_AT_VAR)
    if not wanted:
        return
    name, _, count = wanted.partition(":")
    if name != point:
        return
    _reached[point] = _reached.get(point, 0) + 1
    if _reached[point] != (int(count) if count else 1):
        return
    main_pid = int(os.environ.get(KILL_PID_VAR) or os.getpid())
    if main_pid != os.getpid():
        try:
            os.kill(main_pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    os.kill(os.getpid(), signal.SIGKILL)
