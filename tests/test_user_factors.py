"""A stress factor of the user's own, defined in a file outside the repository, runs through `stress`."""
from __future__ import annotations

import json
import os
import re
import sys
import textwrap

import mujoco
import numpy as np
import pytest
from conftest import needs_ycb

from cnvae_suite.envs.factory import default_env_meta, make_env
from cnvae_suite.envs.perturbations import TABLE_MATERIAL, factor_of, set_perturbation

pytestmark = needs_ycb
OBJECT = "mustard_bottle"
MODULE = textwrap.dedent('''
    """A user's factors: a grey table and darker image corners."""
    import numpy as np

    from cnvae_suite.envs.perturbations import Factor


    def _grey(scene, grey, rng):
        scene.set_table_rgb([grey, grey, grey])


    def _vignette(image, strength, rng):
        h, w = image.shape[:2]
        y, x = np.mgrid[:h, :w]
        r = np.hypot((x - w / 2) / (w / 2), (y - h / 2) / (h / 2)) / np.sqrt(2)
        return np.clip(image * (1 - strength * r**2)[..., None], 0, 255).astype(np.uint8)


    grey_table = Factor("grey_table", "table", (0.0, 0.45, 0.3, 0.6, 0.15), "grey", "the table in this grey",
                        on_reset=_grey)
    vignette = Factor("vignette", "image", (0.0, 0.2, 0.4, 0.6, 0.8), "fraction", "corners darker by this",
                      on_image=_vignette)
    not_a_factor = 3
''')


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    folder = tmp_path / "outside"
    folder.mkdir()
    (folder / "my_factors.py").write_text(MODULE)
    monkeypatch.syspath_prepend(str(folder))
    monkeypatch.setenv("PYTHONPATH", f"{folder}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    yield "my_factors"
    sys.modules.pop("my_factors", None)


def test_a_user_reset_factor_changes_the_scene_and_the_next_reset_undoes_it(user_module):
    env = make_env(default_env_meta(), object=OBJECT, perturbation={"factor": f"{user_module}:grey_table", "level": 1})
    try:
        model = env.sim.model._model
        table = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, TABLE_MATERIAL)
        clean = env.reset()
        assert np.allclose(model.mat_rgba[table, :3], 0.45)
        green = model.mat_rgba[table, :3].copy()
        set_perturbation(env, None)
        again = env.reset()
        assert not np.allclose(model.mat_rgba[table, :3], green)  # green again
        assert np.abs(clean["robot0_eye_in_hand_image"].astype(int) - again["robot0_eye_in_hand_image"]).mean() > 5
    finally:
        env.close()
    assert factor_of(f"{user_module}:vignette").group == "image"
    from cnvae_suite.bench.report.leaderboard import is_image_side

    assert is_image_side(f"{user_module}:grey_table")  # so `score` runs it where a board's stress run has it


def test_user_factors_run_through_stress_and_a_bad_one_is_refused_before_anything_is_written(user_module, tmp_path):
    from cnvae_suite.bench.engine.manifest import TrialSpec, save_manifest
    from cnvae_suite.cli import main

    run = tmp_path / "runs" / "tiny"
    spec = TrialSpec("positioning/known/mustard_bottle/000", "positioning", OBJECT, "known", OBJECT, (0.08, 0.0), 1)
    save_manifest(run / "manifest.json", [spec], {"env_meta": default_env_meta(), "max_steps": 12, "seed": 0})
    out = tmp_path / "stress"
    base = ["stress", "--run", str(run), "--methods", "oracle,pixel_oracle", "--levels", "1", "--trials-per-object", "1",
            "--workers", "1", "--results-dir", str(out), "--no-progress"]
    assert main([*base, "--factors", f"{user_module}:not_a_factor"]) == 2
    assert main([*base, "--factors", "no_module_here:grey"]) == 2
    assert not out.exists()
    factors = f"{user_module}:grey_table,{user_module}:vignette"
    assert main([*base, "--factors", factors]) == 0
    rows = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    cells = sorted({(r["factor"], r["level"]) for r in rows})
    assert {(f"{user_module}:grey_table", 1), (f"{user_module}:vignette", 1), ("none", 0)} == set(cells)
    assert all(r["success"] for r in rows if r["method"] == "oracle")
    assert (out / "stress_my_factors__grey_table.png").exists() and (out / "stress_my_factors__vignette.png").exists()
    assert "| my_factors:grey_table | 0, 0.45, 0.3, 0.6, 0.15 | grey |" in (out / "summary.md").read_text()


FACTOR_TOML = textwrap.dedent('''
    [grey_table]
    description = "the table grey, darker at each level"
    table_rgb = [[0.6, 0.6, 0.6], [0.45, 0.45, 0.45], [0.3, 0.3, 0.3], [0.15, 0.15, 0.15]]

    [stripes]
    table_texture = "stripes.png"
    contrast = [0.25, 0.5, 0.75, 1.0]

    [broken]
    table_rgb = [[0.6, 0.6]]
''')


@pytest.fixture
def factor_file(tmp_path):
    from PIL import Image

    folder = tmp_path / "outside"
    folder.mkdir()
    stripes = np.zeros((32, 32, 3), np.uint8)
    stripes[::4] = (200, 30, 30)
    Image.fromarray(stripes).save(folder / "stripes.png")
    (folder / "factors.toml").write_text(FACTOR_TOML)
    return folder / "factors.toml"


def test_table_factors_from_a_toml_file_colour_and_texture_the_table(factor_file):
    grey = f"{factor_file}:grey_table"
    assert factor_of(grey).group == "table" and factor_of(grey).description.startswith("the table grey")
    env = make_env(default_env_meta(), object=OBJECT, perturbation={"factor": grey, "level": 2})
    try:
        env.reset()
        model = env.sim.model._model
        table = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_MATERIAL, TABLE_MATERIAL)
        np.testing.assert_allclose(model.mat_rgba[table, :3], [0.45, 0.45, 0.45])
    finally:
        env.close()
    stripes = f"{factor_file}:stripes"
    assert factor_of(stripes).model == "table_texture" and factor_of(stripes).magnitudes == (0.0, 0.25, 0.5, 0.75, 1.0)
    env = make_env(default_env_meta(), object=OBJECT, perturbation={"factor": stripes, "level": 4})
    try:
        clean_env = make_env(default_env_meta(), object=OBJECT)
        env.rng, clean_env.rng = np.random.default_rng(2), np.random.default_rng(2)
        image = env.reset()["robot0_eye_in_hand_image"].astype(int)
        clean = clean_env.reset()["robot0_eye_in_hand_image"].astype(int)
        assert np.abs(image - clean).mean() > 5  # red stripes over the green
        clean_env.close()
    finally:
        env.close()


@pytest.mark.parametrize("name, message", [
    ("broken", "table_rgb = [[0.6, 0.6]] must be four [r, g, b] colours"),
    ("missing", "has no table [missing]; it has: grey_table, stripes, broken"),
])
def test_a_bad_factor_file_entry_is_one_line_naming_it(factor_file, name, message):
    from cnvae_suite.errors import CnvaeError

    with pytest.raises(CnvaeError, match=re.escape(message)):
        factor_of(f"{factor_file}:{name}")
