"""Classical image-based visual servoing on a colour blob: the baseline that learns nothing (`blob`).

The object is what does not look like the table: each pixel whose chromaticity (r, g, b over their
sum) or brightness differs from the image's own median (the table fills most of the view) by more
than a threshold. Its centroid in pixels is servoed to the goal pixel through an image Jacobian
``d_pixel = J d_gripper`` fitted by least squares on the data set's consecutive frames, with P
control ``u = gain J^+ (goal - centroid) / max_step_m`` (ViSP's vpDot2 + vpServo, in spirit).

Everything is fitted from the same random-walk data set as the world models (:func:`fit_blob`):
the thresholds (the pair whose centroid best explains the gripper's moves), J, and the goal pixel of
each object (the centroid in the episodes' first frames, taken at the target view). The goal
protocols are the latent methods': the condition's own goal pixel, or one goal for every object
(the mean of the per-object ones). Pixels that stand out in nearly every frame of the data set
(gripper fingers in view) are left out. Segmenting against each image's median adapts to a darker
or tinted light and another table colour without learning anything.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cnvae_suite import portable_linalg as pl
from cnvae_suite.data.dataset import SequenceDataset
from cnvae_suite.envs.planar_xy import scale_into_action_box
from cnvae_suite.envs.pregrasp_positioning import eye_in_hand_image
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import write_json_atomic
from cnvae_suite.policies.stopping import StoppingPolicy

BLOB_FORMAT = "cnvae-suite blob servoing"
BLOB_FILE = "blob.json"  # beside a benchmark run's checkpoints: runs/<profile>/models/blob.json
# (chromaticity, relative brightness) thresholds tried by fit_blob; the best explains the most motion.
THRESHOLD_GRID = ((0.04, 0.25), (0.06, 0.35), (0.08, 0.45), (0.10, 0.55))
STATIC_SHARE = 0.9  # a pixel standing out in more frames than this is part of the camera's view (fingers)
GOAL_ERROR_M = 1e-4  # frames this close to the pre-grasp point show the goal view
STOP_M = 0.0005  # stop once the commanded move is below this (the oracle's tolerance)


@dataclass(frozen=True)
class BlobModel:
    """What `blob` needs at run time: the segmentation thresholds, J and the goal pixels."""

    chroma_threshold: float
    brightness_threshold: float
    jacobian_px_per_m: np.ndarray  # (2, 2): d(row, col) = J d(eef x, eef y)
    goal_px: dict[str, tuple[float, float]]  # object name -> (row, col) at the target view
    static_pixels: tuple[int, ...] = ()  # flat indices of pixels left out (they stand out in every frame)
    fit: dict[str, Any] = field(default_factory=dict)  # how well the fit explains the data

    def centroid(self, image: np.ndarray) -> np.ndarray | None:
        """(row, col) of the object's blob in `image`, None where nothing stands out."""
        return blob_centroid(image, self.chroma_threshold, self.brightness_threshold, self.static_pixels)

    def goal_of(self, condition: str, goal: str) -> np.ndarray:
        """The goal pixel: the condition's own (goal "per_object") or the mean of all (goal "one_goal")."""
        if goal == "one_goal":
            return np.mean(np.array(list(self.goal_px.values()), dtype=float), axis=0)
        if condition not in self.goal_px:
            raise CnvaeError(f"blob model has no goal pixel for {condition!r}; it knows {', '.join(self.goal_px)}")
        return np.asarray(self.goal_px[condition], dtype=float)

    def to_dict(self) -> dict[str, Any]:
        return {"format": BLOB_FORMAT, "chroma_threshold": self.chroma_threshold,
                "brightness_threshold": self.brightness_threshold,
                "jacobian_px_per_m": self.jacobian_px_per_m.tolist(),
                "goal_px": {name: list(map(float, px)) for name, px in self.goal_px.items()},
                "static_pixels": list(self.static_pixels), "fit": self.fit}

    @classmethod
    def load(cls, path: str | Path) -> "BlobModel":
        """Read a model written by :func:`save_blob`; one-line CnvaeError for anything else."""
        try:
            data = json.loads(Path(path).read_text())
        except (OSError, ValueError) as exc:
            raise CnvaeError(f"blob model {path} cannot be read ({exc.__class__.__name__}); rebuild it") from None
        if not isinstance(data, dict) or data.get("format") != BLOB_FORMAT:
            raise CnvaeError(f"{path} is not a blob model (format {BLOB_FORMAT!r}); rebuild it")
        return cls(float(data["chroma_threshold"]), float(data["brightness_threshold"]),
                   np.asarray(data["jacobian_px_per_m"], dtype=float),
                   {name: tuple(px) for name, px in data["goal_px"].items()},
                   tuple(int(i) for i in data.get("static_pixels", ())), dict(data.get("fit", {})))


def object_mask(image: np.ndarray, chroma_threshold: float, brightness_threshold: float) -> np.ndarray:
    """(H, W) bool: pixels unlike the image's median (the table) in chromaticity or brightness."""
    rgb = image.astype(np.float64)
    total = rgb.sum(axis=-1) + 1e-6
    chroma = rgb / total[..., None]
    table_chroma = np.median(chroma.reshape(-1, 3), axis=0)
    table_brightness = np.median(total)
    far_in_colour = np.abs(chroma - table_chroma).max(axis=-1) > chroma_threshold
    far_in_brightness = np.abs(total - table_brightness) > brightness_threshold * table_brightness
    return far_in_colour | far_in_brightness


def blob_centroid(image: np.ndarray, chroma_threshold: float, brightness_threshold: float,
                  static_pixels: tuple[int, ...] = ()) -> np.ndarray | None:
    """(row, col) in pixels of the object's blob, None where no pixel stands out."""
    mask = object_mask(image, chroma_threshold, brightness_threshold)
    if static_pixels:
        mask.reshape(-1)[list(static_pixels)] = False
    rows, cols = np.nonzero(mask)
    if rows.size == 0:
        return None
    return np.array([rows.mean(), cols.mean()])


def fit_blob(dataset: SequenceDataset) -> BlobModel:
    """Fit the thresholds, J and the goal pixels on the data set (see the module docstring)."""
    best: tuple[float, BlobModel] | None = None
    frames = dataset.images.reshape(-1, *dataset.images.shape[2:])
    for chroma_threshold, brightness_threshold in THRESHOLD_GRID:
        masks = np.stack([object_mask(frame, chroma_threshold, brightness_threshold) for frame in frames])
        static = tuple(int(i) for i in np.flatnonzero(masks.mean(axis=0).reshape(-1) > STATIC_SHARE))
        centroids = np.full((len(frames), 2), np.nan)
        for index, mask in enumerate(masks):
            mask.reshape(-1)[list(static)] = False
            rows, cols = np.nonzero(mask)
            if rows.size:
                centroids[index] = rows.mean(), cols.mean()
        centroids = centroids.reshape(*dataset.images.shape[:2], 2)
        d_pixel = (centroids[:, 1:] - centroids[:, :-1]).reshape(-1, 2)
        d_gripper = (dataset.eef_xy[:, 1:] - dataset.eef_xy[:, :-1]).reshape(-1, 2).astype(np.float64)
        usable = np.isfinite(d_pixel).all(axis=1) & (np.linalg.norm(d_gripper, axis=1) > 1e-5)
        if usable.sum() < 10:
            continue
        solution = pl.lstsq(d_gripper[usable], d_pixel[usable])
        jacobian = solution.T  # d_pixel = J d_gripper
        residual = d_pixel[usable] - pl.matmul(d_gripper[usable], solution)
        r2 = 1.0 - float((residual ** 2).sum() / ((d_pixel[usable] - d_pixel[usable].mean(0)) ** 2).sum())
        goals = {}
        at_goal = np.linalg.norm(dataset.object_rel_xy, axis=-1) < GOAL_ERROR_M
        for index, name in enumerate(dataset.object_names):
            mine = at_goal & (dataset.object_ids == index)[:, None] & np.isfinite(centroids).all(axis=-1)
            if mine.any():
                goals[name] = tuple(float(v) for v in centroids[mine].mean(axis=0))
        if len(goals) < len(dataset.object_names):
            continue
        score = r2 * usable.mean()  # explained motion, over the share of frame pairs it could use
        model = BlobModel(chroma_threshold, brightness_threshold, jacobian, goals, static,
                          {"motion_r2": round(r2, 4), "pairs_used": int(usable.sum()),
                           "pairs": int(usable.size), "data": str(dataset.path), "data_fingerprint": dataset.fingerprint})
        if best is None or score > best[0]:
            best = (score, model)
    if best is None:
        raise CnvaeError(f"no blob found in enough frames of {dataset.path} to fit an image Jacobian")
    return best[1]


def save_blob(model: BlobModel, path: str | Path) -> Path:
    """Write the model atomically as JSON; returns the path."""
    write_json_atomic(path, model.to_dict())
    return Path(path)


class BlobPolicy(StoppingPolicy):
    """``obs -> action``: P control of the blob's centroid to the goal pixel through J^+."""

    name = "blob"

    def __init__(self, model: BlobModel, goal_px: np.ndarray, max_step_m: float, gain: float = 1.0,
                 stop_m: float = STOP_M) -> None:
        self.model = model
        self.goal_px = np.asarray(goal_px, dtype=float)
        self.inverse = pl.left_inverse(model.jacobian_px_per_m)
        self.max_step_m = float(max_step_m)
        self.gain = float(gain)
        self.stop_m = float(stop_m)
        super().__init__()

    def __call__(self, obs: dict) -> np.ndarray:
        centroid = self.model.centroid(eye_in_hand_image(obs))
        if centroid is None:  # nothing stands out: hold still and stop
            self.last_info = {"stopped": True, "blob_found": False}
            return np.zeros(2)
        move_m = self.gain * pl.matmul(self.inverse, self.goal_px - centroid)
        self.last_info = {"stopped": bool(pl.norm(move_m) < self.stop_m), "blob_found": True,
                          "centroid_px": centroid.tolist()}
        return scale_into_action_box(move_m / self.max_step_m)
