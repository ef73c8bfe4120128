"""The condition inferred from the image: which known object's one-hot C explains this view best.

The paper hand-picks C (a known object, or an unseen object's ``similar_to``). Here it is chosen by
the model itself (:func:`infer_condition`): for every known condition c, encode the image under c
(encoder mean x_c), decode x_c under c, and score

    score_c = 0.5 * sum_pixels (I - D(x_c, c))^2  [+ kl_weight * KL(q(x | I, c) || N(0, prior_std^2))]

i.e. -log p(I | x_c, c) of the model's Gaussian likelihood (sigma_I = 1, images on the [-0.5, 0.5]
scale of ``world_model.model.preprocess_images``; the constant D/2 log 2 pi is dropped), in nats.
The lowest score wins. The static background costs every condition the same, so the score differs
where the decoder draws the object: its colour and shape.

The other candidate is a classifier head on the encoder's condition-free conv features
(:class:`FeatureClassifier`, multinomial logistic regression fitted post hoc on the training
episodes). ``cnvae-suite evaluate auto-condition`` measures both. The likelihood is the default
(``"condition": "auto"``): as accurate on held-out frames, better far from the target view where
trials start, and it needs nothing but the checkpoint (how it is scored:
``cnvae_suite/bench/report/auto_condition_report.py``; the numbers: docs/history.md).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from cnvae_suite import portable_linalg as pl
from cnvae_suite.errors import CnvaeError

if TYPE_CHECKING:
    from cnvae_suite.world_model.checkpoint import WorldModel

AUTO_CONDITION = "auto"  # the value of ControllerSettings.condition / LatentPController's condition


def require_conditional(world_model: "WorldModel") -> None:
    """One-line CnvaeError for a plain NewtonianVAE: it has no condition to infer."""
    if not world_model.is_conditional:
        raise CnvaeError(f"condition 'auto' needs a CNVAE; the NewtonianVAE in {world_model.path} has no condition to infer")


def image_batch(world_model: "WorldModel", images_uint8: np.ndarray) -> np.ndarray:
    """(B, H, W, 3) uint8 from one image (H, W, 3) or a batch; CnvaeError if the size is not the model's."""
    images = np.asarray(images_uint8)
    if images.ndim == 3:
        images = images[None]
    if images.dtype != np.uint8 or images.ndim != 4 or images.shape[1:] != (*world_model.image_size, 3):
        height, width = world_model.image_size
        raise CnvaeError(f"auto condition needs ({height}, {width}, 3) uint8 images (or a batch of them), got {images.dtype} {images.shape}")
    return images


def condition_scores(world_model: "WorldModel", images_uint8: np.ndarray, kl_weight: float = 0.0,
                     prior_std: float = 1.0, images_per_batch: int = 32) -> np.ndarray:
    """(B, K) scores in nats (lower: explained better) of each image under each of the K known
    conditions, K = len(world_model.object_names), in that order; see the module docstring.

    Each image is encoded and decoded under all K conditions in one batch of B*K.
    """
    import torch

    from cnvae_suite.world_model.model import gaussian_kl, preprocess_images

    require_conditional(world_model)
    images = image_batch(world_model, images_uint8)
    names = world_model.object_names
    conditions = world_model.condition(names, len(names))  # (K, condition_size)
    model, count = world_model.model, len(names)
    scores = []
    with torch.no_grad():
        for start in range(0, len(images), images_per_batch):
            chunk = preprocess_images(torch.from_numpy(images[start:start + images_per_batch]), dequantise=False)
            b = len(chunk)
            repeated = chunk.repeat_interleave(count, dim=0)  # image i under conditions 0..K-1
            condition = conditions.repeat(b, 1)
            mean, std = model.encode(repeated, condition)
            reconstruction = model.decode(mean.float(), condition).float()
            score = 0.5 * (reconstruction - repeated).pow(2).flatten(1).sum(1)
            if kl_weight:
                prior = torch.full_like(mean, float(prior_std))
                score = score + kl_weight * gaussian_kl(mean.float(), std.float(), torch.zeros_like(prior), prior)
            scores.append(score.reshape(b, count))
    return torch.cat(scores).numpy().astype(np.float64)


def infer_condition(world_model: "WorldModel", image_uint8: np.ndarray, kl_weight: float = 0.0) -> tuple[str, dict[str, float]]:
    """(condition name, {condition: score in nats}) that explains an image (H, W, 3) best.

    A batch (B, H, W, 3) is taken as B views of one object: the scores are summed over images.
    CnvaeError for a plain NewtonianVAE.
    """
    total = condition_scores(world_model, image_uint8, kl_weight=kl_weight).sum(0)
    names = world_model.object_names
    return names[int(np.argmin(total))], {name: float(total[i]) for i, name in enumerate(names)}


# -- the other candidate: a classifier head on the encoder's features -------------------------
def encoder_features(world_model: "WorldModel", images_uint8: np.ndarray, batch_size: int = 256) -> np.ndarray:
    """(B, F) float32 conv features of the encoder (before C is appended; F = 1024 at 64x64)."""
    import torch

    from cnvae_suite.world_model.model import preprocess_images

    images = image_batch(world_model, images_uint8)
    out = []
    with torch.no_grad():
        for start in range(0, len(images), batch_size):
            batch = preprocess_images(torch.from_numpy(images[start:start + batch_size]), dequantise=False)
            out.append(world_model.model.encoder.features(batch).float())
    return torch.cat(out).numpy()


@dataclass
class FeatureClassifier:
    """Multinomial logistic regression p(c | features) on standardised encoder features."""

    names: list[str]
    feature_mean: np.ndarray  # (F,)
    feature_scale: np.ndarray  # (F,)
    weights: np.ndarray  # (F, K)
    bias: np.ndarray  # (K,)

    def scores(self, features: np.ndarray) -> np.ndarray:
        """(B, K) -log p(c | image) in nats: lower is likelier, as for :func:`condition_scores`."""
        logits = pl.matmul((features - self.feature_mean) / self.feature_scale, self.weights) + self.bias
        logits = logits - logits.max(1, keepdims=True)
        return np.log(np.exp(logits).sum(1, keepdims=True)) - logits


def fit_feature_classifier(features: np.ndarray, labels: np.ndarray, names: list[str],
                           l2: float = 1e-3, iterations: int = 100) -> FeatureClassifier:
    """Fit :class:`FeatureClassifier` to features (N, F) with labels (N,) in 0..K-1 (L-BFGS, L2 `l2`)."""
    import torch

    if len(features) != len(labels) or len(features) == 0:
        raise CnvaeError(f"need one label per feature row and at least one row, got {len(features)} rows and {len(labels)} labels")
    mean = features.mean(0)
    scale = features.std(0) + 1e-6
    x = torch.from_numpy(((features - mean) / scale).astype(np.float32))
    y = torch.from_numpy(np.asarray(labels, dtype=np.int64))
    weights = torch.zeros(x.shape[1], len(names), requires_grad=True)
    bias = torch.zeros(len(names), requires_grad=True)
    optimiser = torch.optim.LBFGS([weights, bias], max_iter=iterations, line_search_fn="strong_wolfe")

    def closure() -> torch.Tensor:
        optimiser.zero_grad()
        loss = torch.nn.functional.cross_entropy(x @ weights + bias, y) + l2 * weights.pow(2).sum()
        loss.backward()
        return loss

    optimiser.step(closure)
    return FeatureClassifier(list(names), mean, scale, weights.detach().numpy(), bias.detach().numpy())
