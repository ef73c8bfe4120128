"""Training ms a step at each precision, with torch's kernels as they are and capped at AVX2, in one run.

Usage: python benchmarks/precision_speed.py [--steps 10] [--rounds 2]

Each setting runs in its own process (torch reads ATEN_CPU_CAPABILITY and ONEDNN_MAX_CPU_ISA when it
loads), rounds alternate the settings so that load on the machine falls on all of them, and the
figure per setting is the median over its rounds of the median step time. A step is a full
training step of the default config (batch 8, 15 frames, 64x64, 10 conditions: uint8 batch ->
ELBO -> backward -> Adam; benchmarks/train_throughput.py's ``training_step``). Prints one line
per setting with what ``--precision auto`` resolves to there, then one JSON line.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

AVX2_CAP = {"ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2"}
SETTINGS = {  # name -> (extra environment, --precision)
    "default kernels, auto": ({}, "auto"),
    "default kernels, fp32": ({}, "fp32"),
    "AVX2 cap, auto": (AVX2_CAP, "auto"),
    "AVX2 cap, bf16 forced": (AVX2_CAP, "bf16"),
}


def child(precision: str, steps: int) -> dict:
    """Time `steps` training steps in this process at `precision` (after two warm-up steps)."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    import torch
    from train_throughput import training_step

    from cnvae_suite.world_model.config import TrainConfig

    config = TrainConfig(precision=precision, num_threads=1)
    step, _ = training_step(config, 15, 64, 10)
    for _ in range(2):
        step()
    times = []
    for _ in range(steps):
        started = time.perf_counter()
        step()
        times.append(time.perf_counter() - started)
    return {"ms_per_step": 1000 * statistics.median(times), "resolved": config.compute()[1],
            "torch_cpu_capability": str(torch.backends.cpu.get_cpu_capability())}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--rounds", type=int, default=2)
    parser.add_argument("--child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(child(args.child, args.steps)))
        return 0
    found: dict[str, list[dict]] = {name: [] for name in SETTINGS}
    for _ in range(args.rounds):
        for name, (extra, precision) in SETTINGS.items():
            done = subprocess.run([sys.executable, __file__, "--child", precision, "--steps", str(args.steps)],
                                  env={**os.environ, **extra}, capture_output=True, text=True, check=True)
            found[name].append(json.loads(done.stdout.strip().splitlines()[-1]))
    summary = {}
    for name, runs in found.items():
        ms = statistics.median(run["ms_per_step"] for run in runs)
        summary[name] = {"ms_per_step": round(ms, 1), "resolved": runs[0]["resolved"],
                         "torch_cpu_capability": runs[0]["torch_cpu_capability"]}
        print(f"{name:24s} {ms:8.1f} ms a step  (precision {runs[0]['resolved']}, torch kernels {runs[0]['torch_cpu_capability']})")
    print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
