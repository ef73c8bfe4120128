"""What a supervised CNN reads of x, y, z and yaw from the 4-DoF frames: a yardstick for the latent's |r|.

Usage: python research/fourdof_pixel_probe.py [--run-dir runs/fourdof_paper] [--epochs 40] [--seed 0]
           [--condition head|planes] [--yaw angle|doubled] [--out FILE.json]
e.g.   python research/fourdof_pixel_probe.py --out /tmp/probe.json   (after `cnvae-suite fourdof --profile paper`)

The probe is the world model's encoder (the same four strided convolutions) with the object's one-hot
beside its features (the condition the CNVAE gets) and a two-layer head (``--condition planes``: the
one-hot also as constant input planes of the first convolution, the CNVAE's ``condition_planes``),
trained by mean squared error
on the true pose error (in action units) of every frame of the run's 4-D training walks
(``data_4dof.hdf5``; a can's yaw is left out of the loss), then scored on the run's test walks
(``data_4dof_test.hdf5``, a collection of its own seed) with the |Pearson r| the command reports for
the latents. ``--yaw doubled`` has the head output (cos 2 yaw, sin 2 yaw) in place of the angle and
reads the yaw back as atan2 / 2: a circle, which the half-turn-symmetric target is, where a single
axis must jump from +90 to -90 degrees between two frames that look alike. Beside the |r|, the record
keeps how the yaw misses: |r| on the frames within 45 degrees of the target and the rms error mod 180
degrees (an error of 178 degrees is one of 2 for the half-turn-symmetric gripper), pooled and per
object. Labels are what the world models never see, so where the probe falls short of an axis's
target, the frames (at this size and data set), not the world model's loss, are what limits that axis.
Seeded, one torch thread: the same numbers on every run of the same machine.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np
import torch
from torch import nn

from cnvae_suite.bench.experiments.fourdof import AXES, TEST_DATA, object_poses
from cnvae_suite.bench.report.provenance import run_metadata
from cnvae_suite.data.dataset import SequenceDataset, load_dataset
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import write_json_atomic
from cnvae_suite.objects.specs import load_object_specs
from cnvae_suite.world_model.metrics import CENTRAL_YAW_DEG, pearson, yaw_misses
from cnvae_suite.world_model.model import ENCODER_CHANNELS, preprocess_images, with_condition_planes

BATCH = 64
HIDDEN = 256
YAW_READINGS = ("angle", "doubled")


class ConditionedProbe(nn.Module):
    """(B, 3, H, W) images and (B,) object ids -> (B, 4) outputs: the pose error in action units, or
    with ``yaw="doubled"`` (B, 5): x, y, z in action units and (cos 2 yaw, sin 2 yaw)."""

    def __init__(self, image_size: int, objects: int, condition_planes: bool = False, yaw: str = "angle"):
        super().__init__()
        if yaw not in YAW_READINGS:
            raise CnvaeError(f"yaw={yaw!r} is not a yaw reading; use one of {', '.join(YAW_READINGS)}")
        layers: list[nn.Module] = []
        self.condition_planes, self.yaw = condition_planes, yaw
        channels_in, size = 3 + (objects if condition_planes else 0), image_size
        for channels in ENCODER_CHANNELS:
            layers += [nn.Conv2d(channels_in, channels, kernel_size=4, stride=2), nn.ReLU()]
            channels_in, size = channels, (size - 4) // 2 + 1
        self.features = nn.Sequential(*layers, nn.Flatten())
        self.objects = objects
        self.head = nn.Sequential(nn.Linear(channels_in * size * size + objects, HIDDEN), nn.ReLU(), nn.Linear(HIDDEN, 4 if yaw == "angle" else 5))

    def forward(self, images: torch.Tensor, object_ids: torch.Tensor) -> torch.Tensor:
        condition = nn.functional.one_hot(object_ids, self.objects).to(images.dtype)
        if self.condition_planes:
            images = with_condition_planes(images, condition)
        return self.head(torch.cat([self.features(images), condition], dim=1))


def targets(labels: torch.Tensor, mask: torch.Tensor, yaw: str, yaw_scale: float) -> tuple[torch.Tensor, torch.Tensor]:
    """What the probe is trained to output, and its loss mask: the labels, or x, y, z and (cos 2 yaw, sin 2 yaw)."""
    if yaw == "angle":
        return labels, mask
    doubled = 2.0 * labels[:, 3:] * yaw_scale
    return (torch.cat([labels[:, :3], torch.cos(doubled), torch.sin(doubled)], dim=1),
            torch.cat([mask, mask[:, 3:]], dim=1))


def pose_reading(outputs: torch.Tensor, yaw: str, yaw_scale: float) -> torch.Tensor:
    """The probe's outputs as a pose error in action units (the doubled yaw read back as atan2 / 2)."""
    if yaw == "angle":
        return outputs
    return torch.cat([outputs[:, :3], torch.atan2(outputs[:, 4:], outputs[:, 3:4]) / 2.0 / yaw_scale], dim=1)


def frames(dataset: SequenceDataset, names: list[str], symmetric: set[str]) -> tuple[torch.Tensor, ...]:
    """Every frame of `dataset`: images, object ids (in `names`' order), labels in action units, label mask."""
    poses = object_poses(dataset)
    images = preprocess_images(torch.as_tensor(dataset.images.reshape(-1, *dataset.images.shape[2:])), False)
    ids = torch.as_tensor([names.index(dataset.object_names[i]) for i in np.repeat(dataset.object_ids, dataset.steps)])
    scale = torch.as_tensor(dataset.action_scale, dtype=torch.float32)
    labels = torch.as_tensor(poses.reshape(-1, 4), dtype=torch.float32) / scale
    mask = torch.ones_like(labels)
    mask[:, AXES.index("yaw")] = torch.as_tensor([names[i] not in symmetric for i in ids.tolist()], dtype=torch.float32)
    return images, ids, labels, mask


def test_abs_r(probe: ConditionedProbe, test: tuple[torch.Tensor, ...], names: list[str], yaw_scale: float) -> dict:
    """Pooled |r| per axis on the test frames (yaw on the non-round objects), z |r| per object, how the yaw misses."""
    images, ids, labels, mask = test
    with torch.no_grad():
        outputs = torch.cat([probe(images[i:i + 256], ids[i:i + 256]) for i in range(0, len(images), 256)])
    predicted = pose_reading(outputs, probe.yaw, yaw_scale).numpy()
    truth, scored = labels.numpy(), mask.numpy() > 0
    pooled = {axis: round(abs(pearson(predicted[scored[:, j], j], truth[scored[:, j], j])), 4) for j, axis in enumerate(AXES)}
    z = AXES.index("z")
    per_object = {name: round(abs(pearson(predicted[ids.numpy() == k, z], truth[ids.numpy() == k, z])), 4)
                  for k, name in enumerate(names) if (ids.numpy() == k).any()}
    yaw, degrees = AXES.index("yaw"), np.degrees(yaw_scale)
    misses = yaw_misses(predicted[scored[:, yaw], yaw] * degrees, truth[scored[:, yaw], yaw] * degrees,
                        [names[k] for k in ids.numpy()[scored[:, yaw]]])
    return {"abs_r": pooled, "abs_r_z_per_object": per_object, "yaw_misses": misses}


def probe_run(run_dir: Path, epochs: int, seed: int, condition: str = "head", yaw: str = "angle") -> dict:
    """Train the probe on the run's 4-D walks and score it on its test walks every 10 epochs and at the end."""
    train_set, test_set = load_dataset(run_dir / "data_4dof.hdf5"), load_dataset(run_dir / TEST_DATA)
    names = list(train_set.object_names)
    if set(test_set.object_names) - set(names):
        raise CnvaeError(f"{run_dir / TEST_DATA} holds objects the training walks lack: "
                         f"{sorted(set(test_set.object_names) - set(names))}")
    catalog = load_object_specs(())
    symmetric = {name for name in names if name in catalog and catalog[name].yaw_symmetric}
    train, test = frames(train_set, names, symmetric), frames(test_set, names, symmetric)
    torch.manual_seed(seed)
    torch.set_num_threads(1)
    probe = ConditionedProbe(train[0].shape[-1], len(names), condition_planes=condition == "planes", yaw=yaw)
    optimiser = torch.optim.Adam(probe.parameters(), lr=1e-3)
    yaw_scale = float(train_set.action_scale[AXES.index("yaw")])
    images, ids = train[:2]
    labels, mask = targets(*train[2:], yaw, yaw_scale)
    curve, started = {}, time.perf_counter()
    for epoch in range(1, epochs + 1):
        for batch in torch.randperm(len(images)).split(BATCH):
            loss = (((probe(images[batch], ids[batch]) - labels[batch]) ** 2) * mask[batch]).mean()
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
        if epoch % 10 == 0 or epoch == epochs:
            curve[epoch] = test_abs_r(probe, test, names, yaw_scale)
            print(f"epoch {epoch} ({time.perf_counter() - started:.0f} s): test |r| "
                  + ", ".join(f"{a} {v:.3f}" for a, v in curve[epoch]["abs_r"].items()), flush=True)
    return {"run_dir": str(run_dir), "epochs": epochs, "seed": seed, "condition": condition, "yaw": yaw, "train_frames": int(len(images)),
            "test_frames": int(len(test[0])), "test_seed": test_set.attrs.get("seed"), "final": curve[epochs],
            "every_10_epochs": curve, "seconds": round(time.perf_counter() - started, 1)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run-dir", type=Path, default=Path("runs/fourdof_paper"),
                        help="a `cnvae-suite fourdof` run folder holding data_4dof.hdf5 and data_4dof_test.hdf5")
    parser.add_argument("--epochs", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--condition", choices=("head", "planes"), default="head",
                        help="where the object's one-hot enters: beside the conv features (head), or also as input planes")
    parser.add_argument("--yaw", choices=YAW_READINGS, default="angle",
                        help="the head outputs the yaw as an angle, or as (cos 2 yaw, sin 2 yaw) read back by atan2 / 2")
    parser.add_argument("--out", type=Path, help="also write the record here as JSON (refused if the file exists)")
    args = parser.parse_args()
    if args.epochs < 1:
        sys.exit(f"fourdof_pixel_probe.py: --epochs {args.epochs} must be >= 1")
    for name in ("data_4dof.hdf5", TEST_DATA):
        if not (args.run_dir / name).is_file():
            sys.exit(f"fourdof_pixel_probe.py: {args.run_dir / name} does not exist; run "
                     "`cnvae-suite fourdof --profile paper` first (or name its folder with --run-dir)")
    if args.out is not None and args.out.exists():
        sys.exit(f"fourdof_pixel_probe.py: --out {args.out} exists; name a new file")
    try:
        record = run_metadata(["python", *sys.argv], probe_run(args.run_dir, args.epochs, args.seed, args.condition, args.yaw))
    except CnvaeError as error:
        sys.exit(f"fourdof_pixel_probe.py: {error}")
    final = record["final"]
    print("pooled test |r|: " + ", ".join(f"{a} {v:.3f}" for a, v in final["abs_r"].items()))
    print("z |r| per object: " + ", ".join(f"{n} {v:.2f}" for n, v in final["abs_r_z_per_object"].items()))
    misses = final["yaw_misses"]
    print(f"yaw |r| within {CENTRAL_YAW_DEG:g} deg: {misses['abs_r_within_45_deg']:.3f}; "
          f"rms error mod 180: {misses['rms_error_deg_mod_180']:.1f} deg")
    if args.out is not None:
        write_json_atomic(args.out, record)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
