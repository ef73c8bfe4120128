"""Table I and Fig. 3: correlation statistics, the table files, and the latent traversal."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from synthetic_data import (
    SYNTHETIC_OBJECTS,
    make_synthetic_dataset,
    render_frames,
)

from cnvae_suite.bench.report.fig3 import classify_objects, traversal_figure
from cnvae_suite.bench.report.table1 import correlation_table, parse_named_checkpoints, write_correlation_table
from cnvae_suite.cli import main
from cnvae_suite.data.dataset import load_dataset
from cnvae_suite.errors import CnvaeError
from cnvae_suite.world_model.checkpoint import load_world_model
from cnvae_suite.world_model.metrics import (
    bootstrap_correlation,
    matched_correlation,
    pearson,
)


def test_axis_matching_finds_swapped_and_flipped_axes():
    rng = np.random.default_rng(0)
    truth = rng.normal(size=(500, 2))
    latents = np.stack([truth[:, 1] * 3 + 0.1 * rng.normal(size=500), -truth[:, 0] + 0.1 * rng.normal(size=500)], axis=1)
    axes, corr = matched_correlation(latents, truth)
    assert axes == (1, 0)
    assert corr[0] < -0.99 and corr[1] > 0.99
    assert pearson(np.ones(5), np.arange(5.0)) == 0.0


def test_axis_matching_picks_two_of_three_latent_axes():
    rng = np.random.default_rng(1)
    truth = rng.normal(size=(300, 2))
    latents = np.stack([rng.normal(size=300), truth[:, 0], truth[:, 1]], axis=1)
    assert matched_correlation(latents, truth)[0] == (1, 2)


def test_bootstrap_is_seeded_and_brackets_the_estimate():
    rng = np.random.default_rng(2)
    truth = rng.normal(size=(40, 15))
    latents = truth + 0.8 * rng.normal(size=(40, 15))
    estimate = pearson(latents.ravel(), truth.ravel())
    a = bootstrap_correlation(latents, truth, 500, np.random.default_rng(7))
    b = bootstrap_correlation(latents, truth, 500, np.random.default_rng(7))
    np.testing.assert_array_equal(a, b)
    low, high = np.percentile(a, [2.5, 97.5])
    assert low < estimate < high and high - low < 0.2
    # a resample that keeps every episode once is the plain estimate
    single = bootstrap_correlation(latents[:1], truth[:1], 3, np.random.default_rng(0))
    np.testing.assert_allclose(single, pearson(latents[0], truth[0]))


def test_table_one_compares_models_on_the_same_held_out_frames(cnvae_path, nvae_path, tmp_path):
    data = load_dataset(cnvae_path.parent.parent / "data.hdf5")
    models = {"NewtonianVAE": load_world_model(nvae_path), "Conditional NewtonianVAE": load_world_model(cnvae_path)}
    table = correlation_table(models, data, n_bootstrap=100, seed=3)
    assert list(table["model"]) == ["NewtonianVAE", "Conditional NewtonianVAE"]
    assert (table["frames"] == 6 * 15).all() and (table["split"] == "held-out").all()
    for axis in ("x", "y"):
        np.testing.assert_allclose(table[f"abs_corr_{axis}"], table[f"corr_{axis}"].abs())
        assert (table[f"corr_{axis}_low"] <= table[f"corr_{axis}"]).all()
        assert (table[f"abs_corr_{axis}_high"] <= 1.0).all()
    again = correlation_table(models, data, n_bootstrap=100, seed=3)
    pd.testing.assert_frame_equal(table, again)
    # a model's interval does not depend on the models listed before it
    alone = correlation_table({"Conditional NewtonianVAE": models["Conditional NewtonianVAE"]}, data, n_bootstrap=100, seed=3)
    pd.testing.assert_frame_equal(alone.reset_index(drop=True), table.iloc[[1]].reset_index(drop=True), check_dtype=False)
    csv_path, md_path = write_correlation_table(table, tmp_path / "results")
    assert pd.read_csv(csv_path).shape == table.shape
    markdown = md_path.read_text()
    header = markdown.splitlines()[0]
    assert header.count("|") == 7, header  # Model, X, abs X, Y, abs Y, Episodes
    assert "| Conditional NewtonianVAE" in markdown and "abs X" in header and "[" in markdown


def test_a_new_data_set_of_the_same_objects_is_all_unseen(cnvae_path, tmp_path):
    other = tmp_path / "fresh.hdf5"
    make_synthetic_dataset(other, n_objects=2, episodes_per_object=3, steps=15, seed=77)
    table = correlation_table({"cnvae": load_world_model(cnvae_path)}, load_dataset(other), n_bootstrap=50)
    assert table.iloc[0]["split"] == "unseen data set" and table.iloc[0]["episodes"] == 6


def test_objects_are_recognised_by_colour_against_the_background():
    rng = np.random.default_rng(0)
    background = render_frames(np.array([[-100.0, -100.0]]), (0, 0, 0), "disc", 1.0, 64, rng)[0]
    colours = {name: np.array(colour, np.float32) for name, colour, _, _ in SYNTHETIC_OBJECTS[:3]}
    images = [background]
    for name, colour, shape, size in SYNTHETIC_OBJECTS[:3]:
        images.append(render_frames(np.array([[25.0, 30.0]]), colour, shape, size, 64, rng)[0])
    labels = classify_objects(np.stack(images), background, colours)
    assert labels.tolist() == [-1, 0, 1, 2]


def test_traversal_separates_object_identity_from_position(cnvae_path, tmp_path):
    """Fig. 3(b, c): under each condition the decoder draws that object across the latent space."""
    model = load_world_model(cnvae_path)
    labels = traversal_figure(model, tmp_path / "fig.png", title="test", grid_size=12)
    assert (tmp_path / "fig.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert list(labels) == ["condition red_disc", "condition yellow_box"]
    for k, grid in enumerate(labels.values()):
        assert grid.shape == (12, 12)
        assert (grid == k).mean() > 0.5, grid
        assert (grid == 1 - k).mean() < 0.05, grid


def test_nvae_traversal_has_a_single_unconditioned_panel(nvae_path, tmp_path):
    labels = traversal_figure(load_world_model(nvae_path), tmp_path / "nvae.png", title="nvae", grid_size=6)
    assert list(labels) == ["no condition"]


def test_evaluate_cli_writes_table_and_figures(cnvae_path, nvae_path, tmp_path, capsys):
    data = cnvae_path.parent.parent / "data.hdf5"
    out = tmp_path / "results"
    assert main(["evaluate", "correlation", "--data", str(data), "--checkpoint", f"cnvae={cnvae_path}",
                 "--checkpoint", f"nvae={nvae_path}", "--results-dir", str(out), "--bootstrap", "50"]) == 0
    assert (out / "table1_correlation.csv").exists() and (out / "table1_correlation.md").exists()
    assert main(["evaluate", "traversal", "--checkpoint", f"cnvae={cnvae_path}", "--results-dir", str(out), "--grid", "5"]) == 0
    assert (out / "fig3_traversal_cnvae.png").exists()
    capsys.readouterr()
    assert main(["evaluate", "traversal", "--checkpoint", "nopath", "--results-dir", str(out)]) == 2
    err = capsys.readouterr().err
    assert "NAME=PATH" in err and err.count("\n") == 1


def test_named_checkpoints_are_parsed_strictly():
    assert parse_named_checkpoints(["a=x.pt", "b=y=z.pt"]) == {"a": "x.pt", "b": "y=z.pt"}
    with pytest.raises(CnvaeError, match="given twice"):
        parse_named_checkpoints(["a=x.pt", "a=y.pt"])
    with pytest.raises(CnvaeError, match="NAME=PATH"):
        parse_named_checkpoints(["=x.pt"])
