"""The condition inferred from the image: the CNVAE recognises which known object it sees."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest
from synthetic_data import make_synthetic_episodes

from cnvae_suite.bench.engine.methods import MethodContext, resolve_method
from cnvae_suite.cli import main
from cnvae_suite.data.dataset import load_dataset, write_dataset
from cnvae_suite.errors import CnvaeError
from cnvae_suite.policies.auto_condition import condition_scores, infer_condition
from cnvae_suite.policies.latent_p import CNVAEPolicy, ControllerSettings, LatentPController
from cnvae_suite.world_model.checkpoint import load_world_model


@pytest.fixture(scope="module")
def world_model(cnvae_path):
    return load_world_model(cnvae_path)


@pytest.fixture(scope="module")
def training_data(cnvae_path):
    return load_dataset(cnvae_path.parent.parent / "data.hdf5")


def heldout_frames(world_model, dataset) -> tuple[np.ndarray, list[str]]:
    """(episodes, T, H, W, 3) held-out images and each episode's object."""
    index = dataset.episode_indices(world_model.heldout_keys)
    return dataset.images[index], [dataset.object_names[dataset.object_ids[i]] for i in index]


def test_auto_condition_picks_the_right_condition_on_held_out_known_images(world_model, training_data):
    images, objects = heldout_frames(world_model, training_data)
    assert len(set(objects)) == 2
    scores = condition_scores(world_model, images.reshape(-1, *images.shape[2:]))
    picked = np.array(world_model.object_names)[scores.argmin(1)].reshape(images.shape[:2])
    truth = np.array(objects)[:, None]
    assert (picked == truth).mean() >= 0.95  # every frame, the object anywhere in the walk
    assert (picked[:, 0] == truth[:, 0]).all()  # the target view


def test_one_image_gives_a_name_and_a_score_per_condition_and_a_batch_is_one_object(world_model, training_data):
    images, objects = heldout_frames(world_model, training_data)
    name, scores = infer_condition(world_model, images[0, 0])
    assert name == objects[0] and set(scores) == set(world_model.object_names)
    assert scores[name] == min(scores.values())
    assert infer_condition(world_model, images[-1])[0] == objects[-1]
    with pytest.raises(CnvaeError, match="uint8"):
        infer_condition(world_model, images[0, 0].astype(np.float32))


def test_auto_is_accepted_by_the_controller_json_and_picked_once_per_trial(cnvae_path, world_model, training_data):
    settings = ControllerSettings.from_dict({"checkpoint": str(cnvae_path), "condition": "auto"})
    core = LatentPController(world_model, settings.condition, settings.kp, settings.stop_tolerance)
    images, objects = heldout_frames(world_model, training_data)
    first, other = 0, objects.index(next(o for o in objects if o != objects[0]))
    _, info = core.act(images[first, 0])
    assert info["condition"] == objects[first]
    assert np.allclose(info["goal_latent"], world_model.goal_latent(objects[first]))
    assert set(info["condition_scores"]) == set(world_model.object_names)
    _, info = core.act(images[other, 0])  # same trial: the condition stays
    assert info["condition"] == objects[first]
    CNVAEPolicy(core).reset()  # a new trial picks again
    _, info = core.act(images[other, 0])
    assert info["condition"] == objects[other]


def test_a_fixed_condition_is_reported_too(world_model, training_data):
    images, _ = heldout_frames(world_model, training_data)
    name = world_model.object_names[1]
    _, info = LatentPController(world_model, name, 1.0, 0.0).act(images[0, 0])
    assert info["condition"] == name and "condition_scores" not in info


def test_cnvae_auto_method_ignores_the_trials_condition(cnvae_path, world_model, training_data):
    images, objects = heldout_frames(world_model, training_data)
    wrong = next(n for n in world_model.object_names if n != objects[0])
    policy = resolve_method("cnvae.auto").factory(MethodContext(object_name=objects[0], condition=wrong, artifact=str(cnvae_path), max_step_m=0.02))
    policy.reset()
    assert policy.core.act(images[0, 0])[1]["condition"] == objects[0]


def test_the_newtonian_vae_has_no_condition_to_infer(nvae_path, training_data):
    nvae = load_world_model(nvae_path)
    with pytest.raises(CnvaeError, match="NewtonianVAE .* has no condition to infer"):
        LatentPController(nvae, "auto", 1.0, 0.0)
    with pytest.raises(CnvaeError, match="no condition to infer"):
        infer_condition(nvae, training_data.images[0, 0])
    with pytest.raises(CnvaeError, match="no condition to infer"):
        resolve_method("cnvae.auto").factory(MethodContext(object_name="red_disc", condition="red_disc", artifact=str(nvae_path), max_step_m=0.02))


def write_unseen_data(path) -> list[str]:
    """Two synthetic objects the model never saw (3rd and 4th of SYNTHETIC_OBJECTS)."""
    episodes, names = make_synthetic_episodes(n_objects=4, episodes_per_object=2, seed=5)
    unseen = [dataclasses.replace(e, object_id=e.object_id - 2) for e in episodes if e.object_id >= 2]
    write_dataset(path, unseen, names[2:], {"env_name": "SyntheticShapes", "env_kwargs": {"image_size": 64, "max_step_m": 0.02}}, 5)
    return names[2:]


def test_evaluate_auto_condition_writes_confusion_and_unseen_picks(cnvae_path, world_model, tmp_path, capsys):
    unseen_path = tmp_path / "unseen.hdf5"
    unseen_names = write_unseen_data(unseen_path)
    data, out = cnvae_path.parent.parent / "data.hdf5", tmp_path / "results"
    assert main(["evaluate", "auto-condition", "--checkpoint", str(cnvae_path), "--data", str(data),
                 "--unseen-data", str(unseen_path), "--results-dir", str(out)]) == 0
    table = pd.read_csv(out / "auto_condition.csv")
    known = table[(table["set"] == "known held-out") & (table["scorer"] == "likelihood")]
    assert list(known["object"]) == world_model.object_names and (known["accuracy"] >= 0.9).all()
    assert set(table["scorer"]) == {"likelihood", "feature_classifier"}
    unseen = table[table["set"] == "unseen"]
    assert set(unseen["object"]) == set(unseen_names) and set(unseen["majority"]) <= set(world_model.object_names)
    assert (unseen[[f"picked {n}" for n in world_model.object_names]].sum(axis=1) == unseen["images"]).all()
    markdown = (out / "auto_condition.md").read_text()
    assert "Confusion matrix, `likelihood`" in markdown and "similar_to" in markdown
    assert str(tmp_path) not in markdown and str(cnvae_path) not in markdown  # no absolute path: report.path_from
    sidecar = json.loads((out / "auto_condition.json").read_text())
    assert "git_commit" in sidecar and sidecar["summary"][0]["scorer"] == "likelihood"
    assert "wrote" in capsys.readouterr().out
    # the unseen set is not the model's training data: one line, exit 2
    assert main(["evaluate", "auto-condition", "--checkpoint", str(cnvae_path), "--data", str(unseen_path),
                 "--results-dir", str(tmp_path / "other")]) == 2


def test_the_report_is_the_same_file_for_the_same_run_in_another_folder(cnvae_path, training_data, tmp_path):
    """auto_condition.md names the checkpoint by its path from the results folder, not its absolute path."""
    import shutil

    from cnvae_suite.bench.report.auto_condition_report import (
        auto_condition_report,
        write_auto_condition,
        write_benchmark_auto_condition,
    )

    report = auto_condition_report(load_world_model(cnvae_path), training_data)
    pages = []
    for folder in (tmp_path / "one", tmp_path / "elsewhere" / "two"):
        checkpoint = folder / "runs" / "models" / "cnvae" / "checkpoint.pt"
        checkpoint.parent.mkdir(parents=True)
        shutil.copy(cnvae_path, checkpoint)
        _, md_path = write_auto_condition(report, load_world_model(checkpoint), folder / "results")
        pages.append(md_path.read_text())
    assert pages[0] == pages[1] and str(tmp_path) not in pages[0]
    assert pages[0].splitlines()[0].startswith("# Automatic condition: ../runs/models/cnvae/checkpoint.pt (epoch")
    paths = write_benchmark_auto_condition(load_world_model(checkpoint), training_data, [], tmp_path / "bench", {})
    assert str(tmp_path) not in paths[1].read_text()
