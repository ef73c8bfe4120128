"""Training throughput and time-to-correlation of the world model on this machine.

    python benchmarks/train_throughput.py                      # throughput at the default config
    python benchmarks/train_throughput.py --sweep              # decoder / batch / precision alternatives
    python benchmarks/train_throughput.py --convergence        # paper-scale synthetic run to |corr| >= 0.99
    python benchmarks/train_throughput.py --convergence --data data/random_walks.hdf5 --model nvae

Throughput = transitions per second of full training steps (uint8 batch -> dequantised floats ->
ELBO -> backward -> Adam) on random images; peak memory is the process's max RSS. The convergence
run trains on a synthetic data set of the paper's size (10 objects x 30 episodes x 15 steps, from
tests/synthetic_data.py) unless --data is given, evaluates the held-out |corr| after every epoch
and reports the training time until the smaller of the two axes reaches each threshold.
Config fields can be overridden with --set name=value (repeatable).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from cnvae_suite.model import preprocess_images  # noqa: E402
from cnvae_suite.training import TrainConfig, build_model, train  # noqa: E402


def parse_overrides(pairs: list[str]) -> dict:
    """--set name=value pairs, typed like the config field."""
    types = {f.name: f.type for f in dataclasses.fields(TrainConfig)}
    values = {}
    for pair in pairs:
        name, _, raw = pair.partition("=")
        if name not in types:
            raise SystemExit(f"unknown config field {name!r}")
        kind = {"int": int, "float": float, "str": str}.get(types[name], str)
        values[name] = raw.split(",") if name == "objects" else kind(raw)
    return values


def decoder_macs(config: TrainConfig, image_side: int = 64, condition_size: int = 10) -> float:
    """Multiply-accumulates of one decoder pass (convolutions only), in millions."""
    model = build_model(config, (image_side, image_side), condition_size)
    total = 0.0
    grid = image_side // config.decoder_downsample
    size = grid
    for module in model.decoder.modules():
        if isinstance(module, torch.nn.ConvTranspose2d):
            total += size * size * module.in_channels * module.out_channels * module.kernel_size[0] ** 2
            size *= 2
        elif isinstance(module, torch.nn.Conv2d):
            total += size * size * module.in_channels * module.out_channels * module.kernel_size[0] ** 2
    return total / 1e6


def throughput(config: TrainConfig, steps: int = 15, seq_len: int = 15, image_side: int = 64, condition_size: int = 10, repeats: int = 8) -> dict:
    """Transitions/s of training steps at `config` on random data (median of `repeats` timings)."""
    torch.manual_seed(0)
    if config.num_threads:
        torch.set_num_threads(config.num_threads)
    model = build_model(config, (image_side, image_side), condition_size)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr)
    batch = config.batch_size
    images = torch.randint(0, 256, (batch, seq_len, image_side, image_side, 3), dtype=torch.uint8)
    actions = torch.rand(batch, seq_len, 2) * 2 - 1
    condition = torch.zeros(batch, condition_size)
    if condition_size:
        condition[:, 0] = 1
    bf16 = config.use_bf16()

    def step() -> None:
        x = preprocess_images(images, dequantise=True)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            terms = model.elbo_terms(x, actions, condition)
        loss = terms.loss()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()

    for _ in range(2):
        step()
    timings = []
    for _ in range(repeats):
        started = time.perf_counter()
        for _ in range(max(1, steps // repeats)):
            step()
        timings.append((time.perf_counter() - started) / max(1, steps // repeats))
    timings.sort()
    per_step = timings[len(timings) // 2]
    return {
        "batch_size": batch,
        "decoder_downsample": config.decoder_downsample,
        "decoder_channels": config.decoder_channels,
        "bf16": bf16,
        "decoder_mmac_per_image": round(decoder_macs(config, image_side, condition_size), 1),
        "params": sum(p.numel() for p in model.parameters()),
        "ms_per_step": round(per_step * 1000, 1),
        "transitions_per_s": round(batch * (seq_len - 1) / per_step, 0),
        "best_transitions_per_s": round(batch * (seq_len - 1) / timings[0], 0),
        "peak_rss_mb": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 0),
    }


def convergence(config: TrainConfig, data: str | None, thresholds: tuple[float, ...] = (0.9, 0.95, 0.99)) -> dict:
    """Train on `data` (or a paper-scale synthetic set) and report time to each held-out |corr| threshold."""
    with tempfile.TemporaryDirectory() as tmp:
        if data is None:
            from synthetic_data import make_synthetic_dataset

            data = str(Path(tmp) / "synthetic_paper_scale.hdf5")
            make_synthetic_dataset(data, n_objects=10, episodes_per_object=30, steps=15, seed=123)
        started = time.perf_counter()
        path = train(config, data, Path(tmp) / "run", progress=False)
        wall = time.perf_counter() - started
        history = torch.load(path, weights_only=True)["history"]
    train_seconds, reached = 0.0, {}
    for row in history:
        train_seconds += row["seconds"]
        corr = row["heldout_min_abs_corr"]
        for threshold in thresholds:
            if corr != "" and corr >= threshold and threshold not in reached:
                reached[threshold] = {"epoch": row["epoch"], "train_seconds": round(train_seconds, 1)}
    return {
        "epochs": config.epochs,
        "final_min_abs_corr": history[-1]["heldout_min_abs_corr"],
        "train_seconds": round(train_seconds, 1),
        "wall_seconds_incl_eval_and_fit": round(wall, 1),
        "mean_transitions_per_s": round(sum(r["transitions_per_s"] for r in history) / len(history), 0),
        "reached": {str(k): v for k, v in reached.items()},
        "corr_by_epoch": [row["heldout_min_abs_corr"] for row in history],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sweep", action="store_true", help="measure decoder/batch/precision alternatives")
    parser.add_argument("--convergence", action="store_true", help="train a paper-scale run and time |corr| thresholds")
    parser.add_argument("--data", help="data set for --convergence (default: synthetic, paper scale)")
    parser.add_argument("--model", default="cnvae", choices=("cnvae", "nvae"))
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override a config field")
    args = parser.parse_args()
    config = dataclasses.replace(TrainConfig(model=args.model), **parse_overrides(args.set))
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads", flush=True)
    if args.sweep:
        variants = [dict(decoder_downsample=s) for s in (1, 2, 4, 8, 16)]
        variants += [dict(decoder_channels=32), dict(batch_size=4), dict(batch_size=16), dict(batch_size=32), dict(precision="fp32")]
        for variant in variants:
            print(json.dumps({"variant": variant, **throughput(dataclasses.replace(config, **variant), steps=4 if variant.get("decoder_downsample") == 1 else 16)}), flush=True)
    elif args.convergence:
        print(json.dumps({"config": dataclasses.asdict(config), **convergence(config, args.data)}), flush=True)
    else:
        print(json.dumps(throughput(config)), flush=True)


if __name__ == "__main__":
    main()
