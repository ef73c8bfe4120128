"""Training throughput and time-to-correlation of the world model on the machine it runs on.

    python benchmarks/train_throughput.py                      # throughput at the default config
    python benchmarks/train_throughput.py --sweep              # decoder / batch / precision alternatives
    python benchmarks/train_throughput.py --ops                # where a step's time goes (top ops by self CPU time)
    python benchmarks/train_throughput.py --convergence        # paper-scale synthetic run, time to |corr| thresholds
    python benchmarks/train_throughput.py --convergence --data data/random_walks.hdf5 --model nvae
    python benchmarks/train_throughput.py --pipeline runs/bench   # the 4 benchmark models + Table I + Fig. 3

Throughput = transitions per second of full training steps (uint8 batch -> dequantised floats ->
ELBO -> backward -> Adam) on random images; peak memory is the process's max RSS. The convergence
run trains on a synthetic data set of the paper's size (10 objects x 30 episodes x 15 steps, from
tests/synthetic_data.py) unless --data is given, evaluates the held-out |corr| after every epoch
and reports the training time until the smaller of the two axes reaches each threshold.
Config fields can be overridden with --set name=value (repeatable).

The decoder default (s = 4, 64 channels), the damped transition, the x_0 prior, dt, the learning
rate, bf16 and channels-last were chosen with this script; what it measured, and at which commit:
docs/history.md ("Lab notes moved out of the code").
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

from cnvae_suite.world_model.config import TrainConfig, build_model
from cnvae_suite.world_model.model import preprocess_images
from cnvae_suite.world_model.training import train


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


def training_step(config: TrainConfig, seq_len: int = 15, image_side: int = 64, condition_size: int = 10):
    """A full training step at `config` on a fixed random batch (uint8 -> dequantised floats -> ELBO ->
    backward -> Adam), as a function, and the model it trains."""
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
    bf16 = config.compute()[1] == "bf16"

    def step() -> None:
        x = preprocess_images(images, dequantise=True)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            terms = model.elbo_terms(x, actions, condition)
        loss = terms.loss()
        optimiser.zero_grad()
        loss.backward()
        optimiser.step()

    return step, model


def op_profile(config: TrainConfig, steps: int = 5, top: int = 24) -> dict:
    """Where a training step's CPU time goes: the `top` ops by self time, each with its input shapes
    (the first shape says which layer: encoder convs see B*T images, decoder ones B*(T-1))."""
    from torch.profiler import ProfilerActivity, profile

    step, _ = training_step(config)
    for _ in range(2):
        step()
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        for _ in range(steps):
            step()
    events = sorted(prof.key_averages(group_by_input_shape=True), key=lambda e: e.self_cpu_time_total, reverse=True)
    total_us = sum(e.self_cpu_time_total for e in events)
    return {
        "ms_per_step": round(total_us / 1000 / steps, 1),
        "top_ops": [{"op": e.key, "input_shapes": str(e.input_shapes)[:120], "calls_per_step": e.count // steps,
                     "ms_per_step": round(e.self_cpu_time_total / 1000 / steps, 2),
                     "share": round(e.self_cpu_time_total / total_us, 3)} for e in events[:top]],
    }


def throughput(config: TrainConfig, steps: int = 15, seq_len: int = 15, image_side: int = 64, condition_size: int = 10, repeats: int = 8) -> dict:
    """Transitions/s of training steps at `config` on random data (median of `repeats` timings)."""
    step, model = training_step(config, seq_len, image_side, condition_size)
    batch, bf16 = config.batch_size, config.compute()[1] == "bf16"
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
        path = train(config, data, Path(tmp) / "run", progress=True)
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


def pipeline(config: TrainConfig, data: str | None, out: Path, two_objects: tuple[str, str] | None, small_epochs: int) -> dict:
    """The four models the benchmark needs: NVAE + CNVAE on all objects and on two objects (Table I).

    Writes Table I for both settings and Fig. 3 for every model into `out`; returns wall times.
    """
    from cnvae_suite.bench.report.fig3 import traversal_figures
    from cnvae_suite.bench.report.table1 import correlation_table, write_correlation_table
    from cnvae_suite.data.dataset import load_dataset
    from cnvae_suite.world_model.checkpoint import load_world_model

    out.mkdir(parents=True, exist_ok=True)
    if data is None:
        from synthetic_data import make_synthetic_dataset

        data = str(out / "synthetic_paper_scale.hdf5")
        if not Path(data).exists():
            make_synthetic_dataset(data, n_objects=10, episodes_per_object=30, steps=15, seed=123)
    dataset = load_dataset(data)
    pair = list(two_objects or dataset.object_names[:2])
    runs = {
        "nvae_all": dataclasses.replace(config, model="nvae"),
        "cnvae_all": dataclasses.replace(config, model="cnvae"),
        "nvae_two": dataclasses.replace(config, model="nvae", objects=pair, epochs=small_epochs),
        "cnvae_two": dataclasses.replace(config, model="cnvae", objects=pair, epochs=small_epochs),
    }
    seconds, models = {}, {}
    for name, run_config in runs.items():
        started = time.perf_counter()
        path = out / name / "checkpoint.pt"
        if not path.exists():
            path = train(run_config, data, out / name, progress=False, dataset=dataset)
        seconds[name] = round(time.perf_counter() - started, 1)
        models[name] = load_world_model(path)
        print(json.dumps({"trained": name, "seconds": seconds[name]}), flush=True)
    tables = {}
    for setting in ("all", "two"):
        table = correlation_table({f"NewtonianVAE ({setting})": models[f"nvae_{setting}"],
                                   f"Conditional NewtonianVAE ({setting})": models[f"cnvae_{setting}"]}, dataset)
        write_correlation_table(table, out, f"table1_correlation_{setting}")
        tables[setting] = table[["model", "corr_x", "corr_y", "abs_corr_x", "abs_corr_y"]].round(4).to_dict("records")
    traversal_figures(models, out, grid_size=25)
    return {"train_seconds": seconds, "total_train_seconds": round(sum(seconds.values()), 1), "table1": tables}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sweep", action="store_true", help="measure decoder/batch/precision alternatives")
    parser.add_argument("--ops", action="store_true", help="where a training step's time goes: the top ops by self CPU time")
    parser.add_argument("--convergence", action="store_true", help="train a paper-scale run and time |corr| thresholds")
    parser.add_argument("--pipeline", metavar="OUT", type=Path, help="train the four benchmark models into OUT, with Table I and Fig. 3")
    parser.add_argument("--two-objects", default=None, help="the Table I pair for --pipeline, A,B (default: the first two)")
    parser.add_argument("--two-object-epochs", type=int, default=60, help="epochs of the two-object models (5x less data per epoch)")
    parser.add_argument("--data", help="data set for --convergence/--pipeline (default: synthetic, paper scale)")
    parser.add_argument("--model", default="cnvae", choices=("cnvae", "nvae"))
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override a config field")
    parser.add_argument("--out", type=Path, help="with --ops or the default throughput: also write the record, with its "
                                                 "command line and commit, to this JSON file")
    args = parser.parse_args()
    if args.out and (args.sweep or args.pipeline or args.convergence):
        parser.error("--out writes the record of --ops or of the default throughput, not of --sweep, --pipeline or --convergence")
    config = dataclasses.replace(TrainConfig(model=args.model), **parse_overrides(args.set))
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads", flush=True)
    if args.sweep:
        variants = [dict(decoder_downsample=s) for s in (1, 2, 4, 8, 16)]
        variants += [dict(decoder_channels=32), dict(batch_size=4), dict(batch_size=16), dict(batch_size=32), dict(precision="fp32")]
        for variant in variants:
            print(json.dumps({"variant": variant, **throughput(dataclasses.replace(config, **variant), steps=4 if variant.get("decoder_downsample") == 1 else 16)}), flush=True)
    elif args.ops:
        record = op_profile(config)
        print(json.dumps(record, indent=1), flush=True)
    elif args.pipeline:
        pair = tuple(args.two_objects.split(",")) if args.two_objects else None
        print(json.dumps(pipeline(config, args.data, args.pipeline, pair, args.two_object_epochs)), flush=True)
    elif args.convergence:
        print(json.dumps({"config": dataclasses.asdict(config), **convergence(config, args.data)}), flush=True)
    else:
        record = throughput(config)
        print(json.dumps(record), flush=True)
    if args.out:
        from cnvae_suite.bench.report.provenance import run_metadata
        from cnvae_suite.io_utils import write_json_atomic

        write_json_atomic(args.out, {**record, "config": dataclasses.asdict(config), "torch_threads": torch.get_num_threads(),
                                     "provenance": run_metadata(["python", "benchmarks/train_throughput.py", *sys.argv[1:]])})


if __name__ == "__main__":
    main()
