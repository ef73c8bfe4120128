"""Procedural objects: a seed gives the same printed boxes and cylinders every time and another seed
other ones, the colours of a set are distinct and far from the table's green, and every object
builds through the env factory, is seen whole at the start, and the largest ones are grasped."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from cnvae_suite.envs.factory import default_env_meta, make_env
from cnvae_suite.envs.pregrasp_positioning import eye_in_hand_image
from cnvae_suite.errors import CnvaeError
from cnvae_suite.objects.mjcf import object_geometry
from cnvae_suite.objects.procedural import (
    GREEN_HUES_DEG,
    MIN_TABLE_DELTA_E,
    SIZE_LIMITS_M,
    TABLE_RGB,
    ProceduralObject,
    mesh_obj_text,
    procedural_objects,
    procedural_specs,
    rgb_to_lab,
    texture_image,
    write_objects,
    write_procedural_set,
)
from cnvae_suite.objects.specs import load_object_specs
from cnvae_suite.policies.oracle import OraclePolicy


def spec_files(folder):
    return {path.name: path.read_bytes() for path in sorted(folder.iterdir())}


def test_the_same_seed_gives_the_same_objects_meshes_and_textures(tmp_path):
    first, again = procedural_objects(6, seed=3), procedural_objects(6, seed=3)
    assert first == again
    for a, b in zip(first, again):
        assert np.array_equal(texture_image(a), texture_image(b))
        assert mesh_obj_text(a) == mesh_obj_text(b)
    write_procedural_set(tmp_path / "a", 6, seed=3)
    write_procedural_set(tmp_path / "b", 6, seed=3)
    files = spec_files(tmp_path / "a")
    assert len(files) == 1 + 2 * 6  # objects.toml, one .obj and one .png per object
    assert files == spec_files(tmp_path / "b")


def test_a_rewrite_keeps_the_files_so_the_object_cache_stays_valid(tmp_path):
    spec = write_procedural_set(tmp_path, 2, seed=0)
    times = {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()}
    assert write_procedural_set(tmp_path, 2, seed=0) == spec
    assert {p.name: p.stat().st_mtime_ns for p in tmp_path.iterdir()} == times


def test_another_seed_gives_other_objects():
    a, b = procedural_objects(8, seed=0), procedural_objects(8, seed=1)
    assert not {o.name for o in a} & {o.name for o in b}
    assert [o.base_rgb for o in a] != [o.base_rgb for o in b]
    assert [o.size_m for o in a] != [o.size_m for o in b]
    assert not any(np.array_equal(texture_image(x), texture_image(y)) for x, y in zip(a, b))


def test_object_i_does_not_depend_on_how_many_are_made():
    assert procedural_objects(40, seed=2)[:5] == procedural_objects(5, seed=2)


def test_forty_objects_have_distinct_colours_far_from_the_green_table_and_graspable_sizes():
    objects = procedural_objects(40, seed=0)
    lab = rgb_to_lab(np.array([o.base_rgb for o in objects]))
    closest = min(np.linalg.norm(p - q) for p, q in itertools.combinations(lab, 2))
    assert closest > 15.0, f"two base colours are only Delta E {closest:.1f} apart"
    table = rgb_to_lab(np.array([TABLE_RGB]))[0]
    assert np.linalg.norm(lab - table, axis=1).min() >= MIN_TABLE_DELTA_E
    import colorsys
    hues = [360 * colorsys.rgb_to_hsv(*o.base_rgb)[0] for o in objects]
    assert not any(GREEN_HUES_DEG[0] <= h <= GREEN_HUES_DEG[1] for h in hues)
    assert {o.shape for o in objects} == {"box", "cylinder"}
    for o in objects:
        if o.shape == "box":
            x, y, z = (2 * s for s in o.size_m)
            assert SIZE_LIMITS_M["box_x"][0] <= x <= y <= SIZE_LIMITS_M["box_y"][1] + 1e-9, o
        else:
            x, z = 2 * o.size_m[0], 2 * o.size_m[1]
            assert SIZE_LIMITS_M["cylinder_diameter"][0] <= x <= SIZE_LIMITS_M["cylinder_diameter"][1] + 1e-9, o
        assert x <= 0.09 + 1e-9 and 0.03 - 1e-9 <= z <= 0.12 + 1e-9, o  # the 2F-140 closes on x
        assert 0.03 < o.mass_kg < 1.0, o


def test_the_texture_is_printed_with_a_pattern_and_a_numbered_label():
    for obj in procedural_objects(10, seed=0):
        image = texture_image(obj)
        colours = np.unique(image.reshape(-1, 3), axis=0)
        assert len(colours) >= 3, obj.name  # base, print, label (and its digits)
        band = image[int(0.45 * len(image)):int(0.55 * len(image))]
        label = np.round(np.array(obj.label_rgb) * 255)
        assert (np.abs(band - label).max(axis=2) == 0).mean() > 0.5, obj.name  # the label band
        assert (np.abs(band - label).max(axis=2) > 0).any(), obj.name  # with the number on it


def test_the_spec_file_loads_as_mesh_objects_whose_collision_is_the_primitive(tmp_path, monkeypatch):
    monkeypatch.setenv("CNVAE_CACHE_DIR", str(tmp_path))
    specs = procedural_specs(4, seed=0)
    objects = procedural_objects(4, seed=0)
    for spec, obj in zip(specs, objects):
        assert (spec.name, spec.kind) == (obj.name, "mesh")
        assert spec.asset_path("texture", None).is_file() and spec.asset_path("mesh", None).is_file()
        assert [(c.shape, c.size_m) for c in spec.collision] == [(obj.shape, obj.size_m)]
        geometry = object_geometry(spec, None)
        assert geometry.height_m == pytest.approx(obj.height_m, abs=1e-6)
        assert geometry.grasp_width_x_m == pytest.approx(2 * obj.size_m[0], abs=1e-3)
    # a user's catalog holds them as known objects after the packaged ones, in index order
    catalog = load_object_specs([specs[0].spec_file])
    assert list(catalog.known[-4:]) == [o.name for o in objects]


def test_bad_counts_and_seeds_fail_with_a_sentence():
    with pytest.raises(CnvaeError, match="count must be a whole number"):
        procedural_objects(0, seed=0)
    with pytest.raises(CnvaeError, match="seed must be a whole number >= 0"):
        procedural_objects(3, seed=-1)


# ---- in the simulator


def empty_table_image(env) -> np.ndarray:
    env.reset(start_offset_xy_m=(0.0, 0.0))
    env.place_object(env.home_pos_world[:2] + np.array([0.5, 0.5]))
    return env.render_eye_in_hand(64, 64).astype(int)


def seen_whole_at_random_starts(env, starts: int = 3) -> None:
    """At `starts` random starts the object differs from the empty table and stays off the border."""
    empty = empty_table_image(env)
    name = env.object_name
    for _ in range(starts):
        blob = np.abs(eye_in_hand_image(env.reset()).astype(int) - empty).max(axis=2) > 8
        assert blob.sum() > 20, f"{name} is not seen at the start"
        assert not (blob[0].any() or blob[-1].any() or blob[:, 0].any() or blob[:, -1].any()), \
            f"{name} is not fully inside the frame at the start"


def test_every_object_builds_through_the_env_factory_and_is_seen_whole_at_the_start(tmp_path):
    spec_file = write_procedural_set(tmp_path, 4, seed=0)
    for obj in procedural_objects(4, seed=0):
        env = make_env(default_env_meta(), object=obj.name, objects_file=[str(spec_file)], seed=11)
        try:
            seen_whole_at_random_starts(env)
        finally:
            env.close()


def extreme(shape: str, end: int) -> ProceduralObject:
    """The smallest (end 0) or largest (end 1) box or cylinder the generator can make."""
    lim = SIZE_LIMITS_M
    size = (lim["box_x"][end] / 2, lim["box_y"][end] / 2, lim["box_z"][end] / 2) if shape == "box" else \
        (lim["cylinder_diameter"][end] / 2, lim["cylinder_height"][end] / 2)
    return ProceduralObject(f"{('smallest', 'largest')[end]}_{shape}", 0, 0, shape, size, (0.8, 0.2, 0.2), "checks",
                            (0.25, 0.1, 0.1), (0.95, 0.94, 0.9), 0.4 if end else 0.06)


@pytest.mark.parametrize("shape, end", [("box", 1), ("cylinder", 1), ("box", 0)])
def test_the_extreme_sizes_are_in_view_over_most_starts_and_the_oracle_grasps_them(tmp_path, shape, end):
    """Over the start annulus (70-120 mm) the largest box or cylinder the generator can make is fully
    in view at least half the time (more often than the mustard bottle); it and the smallest box are seen
    whole, positioned and grasped."""
    obj = extreme(shape, end)
    spec_file = write_objects(tmp_path, [obj], seed=0)
    env = make_env(default_env_meta(env_name="PreGraspGrasping"), object=obj.name, objects_file=[str(spec_file)], seed=5)
    try:
        rng = np.random.default_rng(0)
        radius, angle = np.sqrt(rng.uniform(0.07**2, 0.12**2, 200)), rng.uniform(0, 2 * math.pi, 200)
        in_view = [env.object_in_view((r * math.cos(a), r * math.sin(a))) for r, a in zip(radius, angle)]
        assert np.mean(in_view) >= 0.5
        seen_whole_at_random_starts(env, starts=2)
        obs = env.reset()
        policy = OraclePolicy(env.controller.max_step_m)
        for _ in range(env.horizon):
            obs, _, _, info = env.step(policy(obs))
            if policy.done(obs):
                break
        assert info["pregrasp_error_m"] < 0.005
        assert env.grasp()["grasp_success"]
    finally:
        env.close()
