"""Time a command against a yardstick measured in the same run: stock robosuite Lift's step cost.

Usage: python benchmarks/pipeline_speed.py [--repeats 2] [--steps 200] [--out FILE.json] -- COMMAND ...
e.g.   python benchmarks/pipeline_speed.py -- cnvae-suite benchmark --profile quick --runs-dir /tmp/speed

A shared machine's absolute speed swings between hours (docs/history.md), so a wall time alone
says more about the hour than about the code. The script times
stock Lift (UR5e, 64x64 eye-in-hand camera, seeded random actions; ``env_step_speed.py``'s worker,
each in a fresh process) ``--repeats`` times before the command and as often after it, then runs
nothing else while the command runs, and reports the command's cost in stock-Lift steps:
wall time / (the median stock step over all yardstick runs). The spread of the yardstick between
before and after says how much the machine's speed moved during the measurement.
"""
from __future__ import annotations

import argparse
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import env_step_speed  # noqa: E402  (the stock-Lift worker lives there)

from cnvae_suite.bench.report.provenance import run_metadata  # noqa: E402
from cnvae_suite.io_utils import write_json_atomic  # noqa: E402


def yardstick(repeats: int, steps: int, seed: int) -> list[float]:
    """Stock Lift's wall ms a step, in `repeats` fresh processes."""
    args = argparse.Namespace(object="mustard_bottle", seed=seed, supersample=None)
    return [env_step_speed.run_worker(args, "stock", steps, 0)["step_ms"] for _ in range(repeats)]


def timed_command(command: list[str]) -> tuple[float, int]:
    """(wall seconds, exit status) of `command`, its output passed through."""
    start = time.perf_counter()
    status = subprocess.run(command).returncode
    return time.perf_counter() - start, status


def measure(command: list[str], repeats: int, steps: int, seed: int) -> dict[str, Any]:
    """The yardstick before, the command, the yardstick after, and the command's cost in stock-Lift steps."""
    before = yardstick(repeats, steps, seed)
    wall_s, status = timed_command(command)
    after = yardstick(repeats, steps, seed)
    step_ms = float(np.median(before + after))
    return {
        "command": command, "exit_status": status, "wall_s": round(wall_s, 1),
        "stock_lift_step_ms_before": [round(v, 2) for v in before],
        "stock_lift_step_ms_after": [round(v, 2) for v in after],
        "stock_lift_step_ms": round(step_ms, 2),
        "cost_stock_lift_steps": round(1000.0 * wall_s / step_ms),
        "yardstick_drift_pct": round(100.0 * (np.median(after) - np.median(before)) / np.median(before), 1),
        "yardstick_steps": steps, "yardstick_repeats": repeats, "seed": seed,
        "when": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


def parse_args(argv: list[str]) -> tuple[argparse.Namespace, list[str]]:
    """The script's options and the command after ``--``; exits with a one-line error on bad input."""
    if "--" not in argv or argv.index("--") == len(argv) - 1:
        sys.exit("pipeline_speed.py: give the command to time after '--', e.g. -- cnvae-suite benchmark --profile quick")
    split = argv.index("--")
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=2, help="stock-Lift processes before and after (default 2)")
    parser.add_argument("--steps", type=int, default=200, help="steps per stock-Lift process (default 200)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, help="also write the record to this JSON file")
    args = parser.parse_args(argv[:split])
    for name in ("repeats", "steps"):
        if getattr(args, name) < 1:
            parser.error(f"--{name} must be at least 1, got {getattr(args, name)}")
    return args, argv[split + 1:]


def main() -> None:
    args, command = parse_args(sys.argv[1:])
    record = measure(command, args.repeats, args.steps, args.seed)
    print(f"{shlex.join(command)}: {record['wall_s']:.1f} s = {record['cost_stock_lift_steps']} stock-Lift steps "
          f"(stock Lift {record['stock_lift_step_ms']:.1f} ms a step; before {record['stock_lift_step_ms_before']}, "
          f"after {record['stock_lift_step_ms_after']}, drift {record['yardstick_drift_pct']:+.1f}%)")
    if args.out:  # with the script's own command line, commit and dirty flag beside the numbers
        write_json_atomic(args.out, {**record, "provenance": run_metadata(["python", "benchmarks/pipeline_speed.py", *sys.argv[1:]])})
    sys.exit(record["exit_status"])


if __name__ == "__main__":
    main()
