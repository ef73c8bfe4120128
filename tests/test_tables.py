"""The table builders lay results out as the paper's Tables II and III, from known trial rows."""
from __future__ import annotations

import json
import math
import subprocess
from pathlib import Path

import pandas as pd
import pytest

from cnvae_suite.bench.report import provenance
from cnvae_suite.bench.report import table1
from cnvae_suite.bench.report import tables
from cnvae_suite.bench.report.provenance import run_metadata
from cnvae_suite.bench.report.tables import grasping_table, positioning_table, write_table
from cnvae_suite.errors import CnvaeError

# --- Table II from the paper: (object, NVAE errors in mm of its successes, CNVAE successes, CNVAE errors mm)
K = 12.76 * math.sqrt(1.5)  # three errors m-K, m, m+K have population std 12.76
TABLE_II = {
    "mustard_bottle": ("Mustard bottle", [53.85 - K, 53.85, 53.85 + K], 50, [1.30]),
    "tomato_soup_can": ("Tomato soup can", [], 50, [2.19]),
    "cracker_box": ("Cracker box", [], 50, [0.25]),
    "master_chef_can": ("Master chef can", [35.61 - 7.35, 35.61 + 7.35], 50, [0.95]),
    "gelatin_box": ("Gelatin box", [], 50, [0.85]),
    "pudding_box": ("Pudding box", [], 50, [0.74, 0.76]),
    "sugar_box": ("Sugar box", [], 50, [0.85]),
    "tuna_fish_can": ("Tuna fish can", [], 50, [1.97]),
    "potted_meat_can": ("Potted meat can", [], 45, [2.18]),
    "power_drill": ("Power drill", [], 50, [0.87]),
}
PAPER_TABLE_II = """\
Mustard bottle|3/50|53.85 ± 12.76|50/50|1.30 ± 0.00
Tomato soup can|0/50|-|50/50|2.19 ± 0.00
Cracker box|0/50|-|50/50|0.25 ± 0.00
Master chef can|2/50|35.61 ± 7.35|50/50|0.95 ± 0.00
Gelatin box|0/50|-|50/50|0.85 ± 0.00
Pudding box|0/50|-|50/50|0.75 ± 0.01
Sugar box|0/50|-|50/50|0.85 ± 0.00
Tuna fish can|0/50|-|50/50|1.97 ± 0.00
Potted meat can|0/50|-|45/50|2.18 ± 0.00
Power drill|0/50|-|50/50|0.87 ± 0.00"""
DISPLAY = {name: entry[0] for name, entry in TABLE_II.items()}
NVAE, CNVAE, ORACLE = "NewtonianVAE", "Conditional NewtonianVAE (Proposed)", "Oracle (true state)"


def row(method, task, object_set, name, index, success, final_error_m, condition=None):
    return {
        "method": method, "trial_id": f"{task}/{object_set}/{name}/{index:03d}", "task": task,
        "object_name": name, "object_set": object_set, "condition": condition or name,
        "success": success, "final_error_m": final_error_m,
    }


def positioning_rows() -> list[dict]:
    """500 trials per method whose counts and errors are the paper's Table II."""
    rows = []
    for name, (_, nvae_errors_mm, cnvae_successes, cnvae_errors_mm) in TABLE_II.items():
        for i in range(50):
            nvae_ok = i < len(nvae_errors_mm)
            rows.append(row("nvae", "positioning", "known", name, i, nvae_ok, nvae_errors_mm[i] / 1000 if nvae_ok else 0.25))
            cnvae_ok = i < cnvae_successes
            error_mm = cnvae_errors_mm[i % len(cnvae_errors_mm)] if cnvae_ok else 90.0
            rows.append(row("cnvae", "positioning", "known", name, i, cnvae_ok, error_mm / 1000))
    return rows


def test_positioning_table_reproduces_the_papers_table_ii_layout():
    df = positioning_table(positioning_rows(), ["nvae", "cnvae"], DISPLAY, list(TABLE_II))
    paper_columns = ["Object", f"{NVAE}: Successes", f"{NVAE}: Error (x10^-3 m)",
                     f"{CNVAE}: Successes", f"{CNVAE}: Error (x10^-3 m)"]
    assert list(df.columns) == paper_columns + [f"{NVAE}: Success 95% CI", f"{CNVAE}: Success 95% CI"]
    body = "\n".join("|".join(values) for values in df[paper_columns].iloc[:-1].itertuples(index=False))
    assert body == PAPER_TABLE_II
    total = df.iloc[-1]
    assert total["Object"] == "Total"
    assert (total[f"{NVAE}: Successes"], total[f"{CNVAE}: Successes"]) == ("5/500", "495/500")
    assert total[f"{CNVAE}: Success 95% CI"] == "[97.7%, 99.6%]"
    assert df.iloc[0][f"{CNVAE}: Success 95% CI"] == "[92.9%, 100.0%]"


def test_method_titles_and_object_names_are_configurable():
    rows = [r for r in positioning_rows() if r["object_name"] == "tomato_soup_can"]
    df = positioning_table(rows, ["cnvae"], {}, ["tomato_soup_can"], method_titles={"cnvae": "CNVAE"})
    assert list(df.columns) == ["Object", "CNVAE: Successes", "CNVAE: Error (x10^-3 m)", "CNVAE: Success 95% CI"]
    assert df["Object"].tolist() == ["Tomato soup can", "Total"]


def test_positioning_table_refuses_missing_or_unlisted_rows():
    rows = [r for r in positioning_rows() if not (r["method"] == "cnvae" and r["object_name"] == "power_drill")]
    with pytest.raises(CnvaeError, match="no positioning rows for cnvae/power_drill"):
        positioning_table(rows, ["nvae", "cnvae"], DISPLAY, list(TABLE_II))
    with pytest.raises(CnvaeError, match="no positioning rows for oracle/mustard_bottle"):
        positioning_table(positioning_rows(), ["nvae", "oracle"], DISPLAY, list(TABLE_II))
    with pytest.raises(CnvaeError, match=r"\['power_drill'\] are not in object_order"):
        positioning_table(positioning_rows(), ["nvae", "cnvae"], DISPLAY, list(TABLE_II)[:-1])


def test_positioning_table_refuses_methods_that_ran_different_trials():
    rows = [r for r in positioning_rows() if r["trial_id"] != "positioning/known/sugar_box/049" or r["method"] != "cnvae"]
    with pytest.raises(CnvaeError, match="different positioning trials of 'sugar_box'.*'cnvae' has 49"):
        positioning_table(rows, ["nvae", "cnvae"], DISPLAY, list(TABLE_II))


def test_bad_rows_are_refused_with_the_trial_named():
    rows = positioning_rows()
    rows[3] = {**rows[3], "success": "yes"}
    with pytest.raises(CnvaeError, match="success='yes'"):
        positioning_table(rows, ["nvae", "cnvae"], DISPLAY, list(TABLE_II))
    rows = positioning_rows() + [positioning_rows()[0]]
    with pytest.raises(CnvaeError, match="appears twice"):
        positioning_table(rows, ["nvae", "cnvae"], DISPLAY, list(TABLE_II))
    rows = [{k: v for k, v in r.items() if k != "condition"} for r in positioning_rows()]
    with pytest.raises(CnvaeError, match=r"lacks the fields \['condition'\]"):
        positioning_table(rows, ["nvae", "cnvae"], DISPLAY, list(TABLE_II))


# --- Table III from the paper: CNVAE successes out of 20, and the condition of each unseen object
KNOWN = {"mustard_bottle": 18, "chocolate_box": 16, "string": 19, "tomato_soup_can": 17, "baseball": 6,
         "sugar_box": 20, "pringles": 18, "cracker_box": 19, "screwdriver": 16, "lock": 17}
UNSEEN = {"tennis_ball": ("baseball", 1), "chip_star": ("pringles", 20), "pringles_b": ("pringles", 19),
          "soup_can": ("tomato_soup_can", 20), "cookie_box": ("tomato_soup_can", 18)}
GRASP_DISPLAY = {"pringles_b": "Pringles B"}


def grasping_rows(nvae_on_unseen: bool = False) -> list[dict]:
    rows = []
    for name, cnvae_successes in KNOWN.items():
        for i in range(20):
            rows.append(row("nvae", "grasping", "known", name, i, False, 0.2))
            rows.append(row("cnvae", "grasping", "known", name, i, i < cnvae_successes, 0.003))
            rows.append(row("oracle", "grasping", "known", name, i, True, 0.001))
    for name, (condition, cnvae_successes) in UNSEEN.items():
        for i in range(20):
            if nvae_on_unseen:
                rows.append(row("nvae", "grasping", "unseen", name, i, i < 2, 0.05, condition))
            rows.append(row("cnvae", "grasping", "unseen", name, i, i < cnvae_successes, 0.003, condition))
            rows.append(row("oracle", "grasping", "unseen", name, i, True, 0.001, condition))
    return rows


def test_grasping_table_reproduces_the_papers_table_iii_layout():
    df = grasping_table(grasping_rows(), GRASP_DISPLAY, list(KNOWN), list(UNSEEN), methods_on_unseen=("cnvae", "oracle"))
    assert list(df.columns)[:5] == ["Object", f"{NVAE}: Successes", "Condition", f"{CNVAE}: Successes", f"{ORACLE}: Successes"]
    assert list(df.columns)[5:] == [f"{t}: Success 95% CI" for t in (NVAE, CNVAE, ORACLE)]
    assert df["Object"].tolist() == [
        "Mustard bottle", "Chocolate box", "String", "Tomato soup can", "Baseball", "Sugar box", "Pringles",
        "Cracker box", "Screwdriver", "Lock", "Known total",
        "Tennis ball", "Chip star", "Pringles B", "Soup can", "Cookie box", "Unseen total", "Total",
    ]
    by_object = df.set_index("Object")
    assert by_object.loc["Mustard bottle", f"{NVAE}: Successes"] == "0/20"
    assert by_object.loc["Mustard bottle", "Condition"] == "Mustard bottle"
    assert by_object.loc["Baseball", f"{CNVAE}: Successes"] == "6/20"
    assert by_object.loc["Tennis ball", "Condition"] == "Baseball"
    assert by_object.loc["Pringles B", "Condition"] == "Pringles"
    assert by_object.loc["Tennis ball", f"{NVAE}: Successes"] == "-"
    assert by_object.loc["Known total", f"{CNVAE}: Successes"] == "166/200 (83.0%)"
    assert by_object.loc["Unseen total", f"{CNVAE}: Successes"] == "78/100 (78.0%)"
    assert by_object.loc["Total", f"{CNVAE}: Successes"] == "244/300 (81.3%)"
    # As in the paper, NewtonianVAE's total counts the known objects it was run on.
    assert by_object.loc["Total", f"{NVAE}: Successes"] == "0/200 (0.0%)"
    assert by_object.loc["Total", f"{ORACLE}: Successes"] == "300/300 (100.0%)"
    assert by_object.loc["Known total", f"{CNVAE}: Success 95% CI"] == "[77.2%, 87.6%]"
    assert by_object.loc["Unseen total", f"{NVAE}: Success 95% CI"] == "-"


def test_grasping_table_runs_every_method_on_unseen_objects_by_default():
    df = grasping_table(grasping_rows(nvae_on_unseen=True), GRASP_DISPLAY, list(KNOWN), list(UNSEEN)).set_index("Object")
    assert df.loc["Unseen total", f"{NVAE}: Successes"] == "10/100 (10.0%)"
    assert df.loc["Total", f"{NVAE}: Successes"] == "10/300 (3.3%)"


def test_grasping_table_refuses_missing_rows():
    with pytest.raises(CnvaeError, match="no grasping rows for nvae/tennis_ball"):
        grasping_table(grasping_rows(), GRASP_DISPLAY, list(KNOWN), list(UNSEEN))
    rows = [r for r in grasping_rows() if r["object_name"] != "lock" or r["method"] != "oracle"]
    with pytest.raises(CnvaeError, match="oracle/lock"):
        grasping_table(rows, GRASP_DISPLAY, list(KNOWN), list(UNSEEN), methods_on_unseen=("cnvae", "oracle"))
    with pytest.raises(CnvaeError, match="not in methods_on_unseen"):
        grasping_table(grasping_rows(nvae_on_unseen=True), GRASP_DISPLAY, list(KNOWN), list(UNSEEN), methods_on_unseen=("cnvae",))


def test_grasping_table_without_unseen_objects_has_no_unseen_rows():
    rows = [r for r in grasping_rows() if r["object_set"] == "known"]
    df = grasping_table(rows, GRASP_DISPLAY, list(KNOWN), [], methods=("cnvae",))
    assert df["Object"].tolist()[-2:] == ["Known total", "Total"]
    assert list(df.columns) == ["Object", "Condition", f"{CNVAE}: Successes", f"{CNVAE}: Success 95% CI"]


# --- files --------------------------------------------------------------------------------------


def test_write_table_writes_csv_markdown_and_sidecar(tmp_path):
    df = positioning_table(positioning_rows(), ["nvae", "cnvae"], DISPLAY, list(TABLE_II))
    paths = write_table(df, tmp_path / "results", "table2_positioning", {"command": ["cnvae-suite", "benchmark"], "seed": 0})
    assert sorted(p.name for p in (tmp_path / "results").iterdir()) == [
        "table2_positioning.csv", "table2_positioning.json", "table2_positioning.md"]
    assert pd.read_csv(paths["csv"], keep_default_na=False).equals(df)
    markdown = paths["md"].read_text(encoding="utf-8")
    assert markdown.startswith("| Object") and "495/500" in markdown and "53.85 ± 12.76" in markdown
    sidecar = json.loads(paths["json"].read_text())
    assert sidecar["seed"] == 0 and sidecar["table"] == "table2_positioning" and "table_generated_utc" in sidecar


def test_write_table_leaves_the_old_files_whole_when_a_write_fails(tmp_path, monkeypatch):
    df = pd.DataFrame({"Object": ["Mustard bottle"], "Successes": ["50/50"]})
    paths = write_table(df, tmp_path, "t", {})
    before = {kind: path.read_bytes() for kind, path in paths.items()}

    def broken_markdown(self, *args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(pd.DataFrame, "to_markdown", broken_markdown)
    with pytest.raises(OSError):
        write_table(pd.DataFrame({"Object": ["Lock"], "Successes": ["17/20"]}), tmp_path, "t", {})
    assert paths["md"].read_bytes() == before["md"] and paths["json"].read_bytes() == before["json"]
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    with pytest.raises(CnvaeError, match="table stem"):
        write_table(df, tmp_path, "../t", {})


def test_run_metadata_records_command_versions_and_time():
    meta = run_metadata(["cnvae-suite", "benchmark", "--profile", "quick"], {"seeds": {"manifest": 0}})
    assert meta["command_line"] == "cnvae-suite benchmark --profile quick"
    assert meta["seeds"] == {"manifest": 0}
    assert meta["versions"]["python"] and "numpy" in meta["versions"] and "torch" in meta["versions"]
    assert meta["git_commit"] == "unknown" or len(meta["git_commit"]) == 40
    assert meta["utc_time"].endswith("+00:00")
    import torch

    # which kernels torch ran (AVX-512 and AVX2 machines train other weights: runtime.torch_cpu_capability)
    assert meta["torch_cpu_capability"] == torch.backends.cpu.get_cpu_capability()


def test_git_state_reports_commit_and_dirty_flag(monkeypatch, tmp_path):
    answers = {"--show-toplevel": str(tmp_path), "HEAD": "a" * 40, "--porcelain": " M cnvae_suite/trials.py"}

    def fake_git(args, **kwargs):
        out = next(v for k, v in answers.items() if k in args)
        return subprocess.CompletedProcess(args, 0, stdout=out + "\n", stderr="")

    monkeypatch.setattr(provenance.subprocess, "run", fake_git)
    assert provenance._git_state(tmp_path) == ("a" * 40, True)
    assert provenance._git_state(tmp_path / "elsewhere") == ("unknown", None)  # inside another repository


def test_git_state_outside_a_checkout_is_unknown(tmp_path):
    assert provenance._git_state(Path(tmp_path)) == ("unknown", None)


# --- beside the paper's columns: tighter thresholds, several training seeds, the paper's own numbers


def test_tighter_thresholds_and_the_papers_numbers_follow_the_papers_columns():
    df = positioning_table(positioning_rows(), ["nvae", "cnvae"], DISPLAY, list(TABLE_II), thresholds_mm=(1, 20), paper=True)
    plain = positioning_table(positioning_rows(), ["nvae", "cnvae"], DISPLAY, list(TABLE_II))
    assert list(df.columns)[:len(plain.columns)] == list(plain.columns)  # old readers find every column where it was
    pd.testing.assert_frame_equal(df[plain.columns], plain)
    by_object = df.set_index("Object")
    assert by_object.loc["Mustard bottle", f"{CNVAE}: Successes < 1 mm"] == "0/50"  # its errors are 1.30 mm
    assert by_object.loc["Cracker box", f"{CNVAE}: Successes < 1 mm"] == "50/50"
    assert by_object.loc["Total", f"{CNVAE}: Successes < 20 mm"] == "495/500"
    assert by_object.loc["Total", f"{NVAE}: Successes < 20 mm"] == "0/500"
    assert by_object.loc["Mustard bottle", f"Paper {NVAE}: Successes"] == "3/50"
    assert by_object.loc["Mustard bottle", f"Paper {NVAE}: Error (x10^-3 m)"] == "53.85 ± 12.76"
    assert by_object.loc["Potted meat can", f"Paper {CNVAE}: Successes"] == "45/50"
    assert by_object.loc["Total", f"Paper {CNVAE}: Successes"] == "495/500"
    # Our rows that the paper has no number for read "-"
    other = positioning_table([r for r in positioning_rows() if r["object_name"] == "sugar_box"], ["cnvae"],
                              {"sugar_box": "Tea box"}, ["sugar_box"], paper=True)
    assert other.iloc[0][f"Paper {CNVAE}: Successes"] == "-"


def test_the_papers_table_iii_sits_beside_ours_with_its_conditions():
    df = grasping_table(grasping_rows(), GRASP_DISPLAY, list(KNOWN), list(UNSEEN), methods_on_unseen=("cnvae", "oracle"),
                        thresholds_mm=(5,), paper=True).set_index("Object")
    assert df.loc["Baseball", f"Paper {CNVAE}: Successes"] == "6/20"
    assert df.loc["Tennis ball", "Paper Condition"] == "Baseball"
    assert df.loc["Tennis ball", f"Paper {NVAE}: Successes"] == "-"
    assert df.loc["Known total", f"Paper {CNVAE}: Successes"] == "166/200 (83.0%)"
    assert df.loc["Unseen total", f"Paper {CNVAE}: Successes"] == "78/100 (78.0%)"
    assert df.loc["Total", f"Paper {NVAE}: Successes"] == "0/200 (0.0%)"
    assert df.loc["Known total", f"{CNVAE}: Positioned < 5 mm"] == "200/200"  # the positioning error before the grasp
    assert df.loc["Tennis ball", f"{NVAE}: Positioned < 5 mm"] == "-"


def test_several_training_seeds_pool_the_counts_and_report_the_spread():
    rows = []
    for seed, drop in ((0, 0), (1, 5), (2, 10)):  # CNVAE fails `drop` more mustard-bottle trials per seed
        for r in positioning_rows():
            fail = r["method"] == "cnvae" and r["object_name"] == "mustard_bottle" and int(r["trial_id"][-3:]) < drop
            rows.append({**r, "train_seed": seed, **({"success": False, "final_error_m": 0.09} if fail else {})})
    df = positioning_table(rows, ["nvae", "cnvae"], DISPLAY, list(TABLE_II)).set_index("Object")
    assert df.loc["Mustard bottle", f"{CNVAE}: Successes"] == "135/150"
    assert df.loc["Mustard bottle", f"{CNVAE}: Success over seeds"] == "90.0 ± 10.0% (3 seeds)"
    assert df.loc["Total", f"{NVAE}: Success over seeds"] == "1.0 ± 0.0% (3 seeds)"
    assert df.loc["Cracker box", f"{CNVAE}: Error over seeds (x10^-3 m)"] == "0.25 ± 0.00 (3 seeds)"
    summary = tables.seed_summary(rows, ["cnvae"], thresholds_mm=(5,))
    assert summary["cnvae"]["positioning"]["1"]["successes"] == 490
    assert summary["cnvae"]["positioning"]["2"]["below_5_mm"] == 485


def test_a_seed_missing_trials_is_refused():
    rows = [{**r, "train_seed": s} for s in (0, 1) for r in positioning_rows()]
    rows = [r for r in rows if not (r["train_seed"] == 1 and r["method"] == "cnvae" and r["trial_id"].endswith("sugar_box/007"))]
    with pytest.raises(CnvaeError, match="training seed 1 of 'cnvae' ran 49 of the 50 positioning trials of 'sugar_box'"):
        positioning_table(rows, ["nvae", "cnvae"], DISPLAY, list(TABLE_II))


def test_table_one_carries_the_papers_rows_and_the_mean_over_seeds(tmp_path):
    table = pd.DataFrame([
        {"model": "cnvae_table1", "train_seed": seed, "condition_size": 2, "objects": 2, "episodes": 6, "frames": 90,
         "split": "held-out", **{f"{p}_{a}{s}": v + d for p in ("corr", "abs_corr") for a in ("x", "y")
                                 for s, d in (("", 0.0), ("_low", -0.01), ("_high", 0.01))}}
        for seed, v in ((0, 0.99), (1, 0.97))
    ])
    summary = table1.seed_summary_rows(table)
    mean = summary.iloc[-1]
    assert mean["train_seed"] == "mean of 2" and mean["abs_corr_x"] == pytest.approx(0.98)
    assert mean["abs_corr_x_seed_std"] == pytest.approx(0.02 / math.sqrt(2))
    _, md_path = table1.write_correlation_table(summary, tmp_path, paper=True)
    markdown = md_path.read_text()
    assert "0.980 ± 0.014 (mean of 2 seeds)" in markdown
    assert "| Paper NewtonianVAE" in markdown and "0.829" in markdown and "0.722" in markdown
    written = pd.read_csv(tmp_path / "table1_correlation.csv")
    paper = written.set_index("model").loc["Paper Conditional NewtonianVAE (Proposed)"]
    assert (paper["abs_corr_x"], paper["abs_corr_y"], paper["objects"]) == (0.897, 0.722, 2)


def test_the_ablation_ladder_table_has_every_rung_model_and_goal_and_the_papers_rows(tmp_path):
    from cnvae_suite.bench.experiments import ablation
    from cnvae_suite.bench.report import ablation_report

    rows, correlations = [], {}
    for i, rung in enumerate(ablation.RUNGS):
        for model in ablation.MODELS:
            correlations[rung.train_key, model] = {"abs_corr_x": 0.9, "abs_corr_x_low": 0.85, "abs_corr_x_high": 0.95,
                                                   "abs_corr_y": 0.8, "abs_corr_y_low": 0.7, "abs_corr_y_high": 0.9}
            for goal in ablation.GOALS:
                rows += [{"rung": rung.name, "model": model, "goal": goal, "final_error_m": e / 1000}
                         for e in (1.0 + i, 8.0, 90.0)]
    table = ablation_report.ablation_table(ablation.RUNGS, rows, correlations)
    assert len(table) == len(ablation.RUNGS) * 4 + 2
    first = table.iloc[0]
    assert (first["rung"], first["control"], first["successes"], first["below_5_mm"], first["below_10_mm"]) == \
        ("paper", "latent_units", 2, 1, 2)
    assert first["error_mm_median"] == pytest.approx(8.0) and first["error_mm_mean"] == pytest.approx(4.5)
    published = table[table["rung"] == "published"].set_index("model")
    assert (published.loc["cnvae", "successes"], published.loc["nvae", "abs_corr_y"]) == (495, 0.5)
    assert ablation.method_name("cnvae", "one_goal", "latent_units") == "cnvae.latent_units.one_goal"
    paths = ablation_report.write_ablation(table, ablation.RUNGS, tmp_path, {"command": ["cnvae-suite", "ablation"]})
    markdown = paths["md"].read_text()
    assert "| 0. paper" in markdown and "0.900 [0.850, 0.950]" in markdown and "495/500" in markdown
    assert paths["png"].stat().st_size > 0 and json.loads(paths["json"].read_text())["rows"][0]["rung"] == "paper"
