"""How much of each object's height its 4-DoF frames show: its pixel area against the height error.

Usage: python research/fourdof_height_in_pixels.py [--run-dir runs/fourdof_paper] [--data data_4dof_test.hdf5]
           [--out FILE.json]
e.g.   python research/fourdof_height_in_pixels.py --out /tmp/height.json   (after `cnvae-suite fourdof --profile paper`)

The eye-in-hand camera looks down, so a lower gripper sees the object larger. For every frame of a
run's walks (by default its test walks) in which the object does not touch the image border, the
object's pixels are those further than ``--threshold`` (RGB distance) from the table's colour (the
median of the first frames' corners), and the square root of their count is its apparent size.
Per object the script reports |Pearson r| of that size with the true height error, its slope
(pixels per 10 mm) and the height error the fit's residual stands for (mm). A high |r| says the
height is in the frames; a latent or a probe that reads less of it leaves information unused.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np

from cnvae_suite.bench.experiments.fourdof import TEST_DATA, object_poses
from cnvae_suite.bench.report.provenance import run_metadata
from cnvae_suite.data.dataset import SequenceDataset, load_dataset
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import write_json_atomic
from cnvae_suite.world_model.metrics import pearson

HEIGHT = 2  # the height error's column in object_rel_pose (x, y, z, yaw)


def apparent_size(images: np.ndarray, table_rgb: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, H, W, 3) uint8 -> sqrt of each frame's object pixel count (N,), and whether it is clear of the border (N,)."""
    foreground = np.linalg.norm(images.astype(np.float32) - table_rgb, axis=-1) > threshold
    border = foreground[:, 0, :].any(1) | foreground[:, -1, :].any(1) | foreground[:, :, 0].any(1) | foreground[:, :, -1].any(1)
    return np.sqrt(foreground.sum(axis=(1, 2))), ~border


def height_in_pixels(dataset: SequenceDataset, threshold: float) -> dict[str, dict]:
    """Per object: frames used, |r| of apparent size with the height error, slope and residual in mm."""
    poses = object_poses(dataset)
    table_rgb = np.median(dataset.images[:, 0, :4, :4].reshape(-1, 3), axis=0).astype(np.float32)
    record = {}
    for object_id, name in enumerate(dataset.object_names):
        walks = dataset.object_ids == object_id
        images = dataset.images[walks].reshape(-1, *dataset.images.shape[2:])
        height = poses[walks][..., HEIGHT].reshape(-1).astype(np.float64)
        size, clear = apparent_size(images, table_rgb, threshold)
        if not size.any():
            raise CnvaeError(f"{name}: no pixel is further than --threshold {threshold:g} from the table's colour")
        if clear.sum() < 3 or np.ptp(height[clear]) == 0:
            raise CnvaeError(f"{name}: only {int(clear.sum())} frames clear of the border with distinct heights; "
                             "need 3 or more (is --threshold right for this table?)")
        slope, offset = np.polyfit(height[clear], size[clear], 1)
        residual = size[clear] - (slope * height[clear] + offset)
        record[name] = {"frames": int(clear.sum()), "abs_r": round(abs(pearson(size[clear], height[clear])), 4),
                        "px_per_10mm": round(float(slope) / 100, 3), "mean_size_px": round(float(size[clear].mean()), 2),
                        "residual_as_height_mm": round(float(residual.std() / abs(slope) * 1000), 2) if slope else None}
    return record


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run-dir", type=Path, default=Path("runs/fourdof_paper"), help="a `cnvae-suite fourdof` run folder")
    parser.add_argument("--data", default=TEST_DATA, help=f"the data set in it to read (default {TEST_DATA})")
    parser.add_argument("--threshold", type=float, default=40.0, help="RGB distance from the table's colour that counts as object")
    parser.add_argument("--out", type=Path, help="also write the record here as JSON (refused if the file exists)")
    args = parser.parse_args()
    path = args.run_dir / args.data
    if not path.is_file():
        sys.exit(f"fourdof_height_in_pixels.py: {path} does not exist; run `cnvae-suite fourdof --profile paper` first "
                 "(or name its folder with --run-dir)")
    if not 0 < args.threshold < 442:
        sys.exit(f"fourdof_height_in_pixels.py: --threshold {args.threshold} must be in (0, 442), an RGB distance")
    if args.out is not None and args.out.exists():
        sys.exit(f"fourdof_height_in_pixels.py: --out {args.out} exists; name a new file")
    try:
        objects = height_in_pixels(load_dataset(path), args.threshold)
    except CnvaeError as error:
        sys.exit(f"fourdof_height_in_pixels.py: {error}")
    for name, row in objects.items():
        print(f"{name:<18} {row['frames']:>5} frames  |r| {row['abs_r']:.3f}  {row['px_per_10mm']:+.2f} px per 10 mm  "
              f"residual {row['residual_as_height_mm']} mm")
    if args.out is not None:
        write_json_atomic(args.out, run_metadata(["python", *sys.argv], {"data": str(path), "threshold": args.threshold,
                                                                          "objects": objects}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
