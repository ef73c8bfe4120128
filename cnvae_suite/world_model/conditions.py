"""The one truth for the condition (one-hot) order: a model's ``object_names``.

A model trained on a data set conditions on the data set's objects in data-set order (the order
``cnvae-suite collect --objects`` wrote them), filtered to ``TrainConfig.objects``; the checkpoint
stores that list as ``object_names`` and index i of the one-hot vector is ``object_names[i]``.
The catalog's order (tasks/objects.toml) plays no part.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np

if TYPE_CHECKING:
    import torch


def one_hot_conditions(object_ids: np.ndarray, dataset_names: Sequence[str], model_names: Sequence[str], condition_size: int) -> "torch.Tensor":
    """(N, condition_size) one-hot conditions of data-set object ids; (N, 0) for the NewtonianVAE."""
    import torch

    conditions = torch.zeros(len(object_ids), condition_size)
    if condition_size:
        index = [model_names.index(dataset_names[i]) for i in object_ids]
        conditions[torch.arange(len(object_ids)), torch.tensor(index)] = 1.0
    return conditions
