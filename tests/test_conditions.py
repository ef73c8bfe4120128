"""One truth for the condition order: one-hot index i is the checkpoint's object_names[i], which is
the data set's order (filtered), whatever the catalog or the --objects order says."""
from __future__ import annotations

import numpy as np

from cnvae_suite.data.dataset import load_dataset
from cnvae_suite.world_model.checkpoint import load_world_model, read_checkpoint
from cnvae_suite.world_model.conditions import one_hot_conditions


def test_one_hot_index_is_the_position_in_object_names(cnvae_path):
    model = load_world_model(cnvae_path)
    data = load_dataset(read_checkpoint(cnvae_path)["dataset"]["path"])
    condition = model.condition(list(model.object_names), len(model.object_names)).numpy()
    assert np.array_equal(condition, np.eye(len(model.object_names)))
    assert model.object_names == [n for n in data.object_names if n in model.object_names]


def test_data_set_ids_map_through_names_not_positions():
    # Data set order (a, b, c); a model trained on (c, a) only: c is index 0, a index 1.
    ids = np.array([0, 2, 2, 0])
    onehot = one_hot_conditions(ids, ["a", "b", "c"], ["c", "a"], 2).numpy()
    assert onehot.tolist() == [[0, 1], [1, 0], [1, 0], [0, 1]]
