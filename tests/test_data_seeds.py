"""Several data seeds in one benchmark: their rows pooled, their spread reported apart from the training seeds'."""
from __future__ import annotations

from pathlib import Path

import pandas as pd
import pytest

from cnvae_suite.bench.experiments.data_seeds import (
    DataSeedRun,
    combined_rows,
    combined_table1,
    data_run_dir,
    data_seeds_of,
)
from cnvae_suite.bench.report.table1 import correlation_markdown
from cnvae_suite.bench.report.tables import grasping_table, positioning_table, seed_summary
from cnvae_suite.cli import main
from cnvae_suite.errors import CnvaeError

OBJECT = "mustard_bottle"


def trial_rows(successes: int, n: int = 10, task: str = "positioning", error_m: float = 0.002) -> list[dict]:
    return [{"method": "cnvae", "trial_id": f"{task}/known/{OBJECT}/{i:03d}", "task": task, "object_name": OBJECT,
             "object_set": "known", "condition": OBJECT, "success": i < successes,
             "final_error_m": error_m if i < successes else 0.09} for i in range(n)]


def part(seed: int, rows_by_train_seed: dict[int, list[dict]]) -> DataSeedRun:
    rows = [{**r, "train_seed": t} for t, rows in rows_by_train_seed.items() for r in rows]
    table1 = pd.DataFrame([{"model": "cnvae", "train_seed": t, "corr_x": 0.99 - 0.01 * seed - 0.001 * t,
                            "abs_corr_x": 0.99 - 0.01 * seed - 0.001 * t, "corr_y": 0.98, "abs_corr_y": 0.98,
                            "split": "held-out"} for t in rows_by_train_seed])
    return DataSeedRun(seed, Path(f"runs/p{seed}"), Path("data.hdf5"), {}, {t: {} for t in rows_by_train_seed}, {},
                       rows, table1)


@pytest.fixture
def parts() -> list[DataSeedRun]:
    # data seed 0: training seeds 0 and 1 (10/10, 6/10); data seeds 1 and 2: their own training seed (8/10, 4/10)
    return [part(0, {0: trial_rows(10), 1: trial_rows(6)}), part(1, {1: trial_rows(8)}), part(2, {2: trial_rows(4)})]


def test_rows_of_several_data_seeds_keep_apart_and_a_single_one_is_unchanged(parts):
    rows = combined_rows(parts)
    assert len(rows) == 40 and len({(r["trial_id"], r["train_seed"]) for r in rows}) == 40
    assert {r["data_seed"] for r in rows} == {0, 1, 2}
    assert all(r["trial_id"].startswith(f"seed{r['data_seed']}/positioning/") for r in rows)
    assert combined_rows(parts[:1]) == parts[0].rows


def test_tables_pool_every_data_seed_and_report_both_spreads_apart(parts):
    table = positioning_table(combined_rows(parts), ["cnvae"], {OBJECT: "Mustard bottle"}, [OBJECT],
                              method_titles={"cnvae": "CNVAE"})
    total = table[table["Object"] == "Total"].iloc[0]
    assert total["CNVAE: Successes"] == "28/40"
    # training seeds on data seed 0 alone: 100% and 60%; data seeds on their first training seed: 100, 80, 40%
    assert total["CNVAE: Success over seeds"] == "80.0 ± 28.3% (2 seeds)"
    assert total["CNVAE: Success over data seeds"] == "73.3 ± 30.6% (3 data seeds)"
    assert total["CNVAE: Error over data seeds (x10^-3 m)"] == "2.00 ± 0.00 (3 data seeds)"
    assert set(seed_summary(combined_rows(parts), ["cnvae"])["cnvae"]["positioning"]) == {"data0/0", "data0/1", "data1/1",
                                                                                        "data2/2"}


def test_a_data_seed_missing_trials_of_a_training_seed_is_refused(parts):
    rows = [r for r in combined_rows(parts) if not (r["data_seed"] == 0 and r["train_seed"] == 1
                                                   and r["trial_id"].endswith("009"))]
    with pytest.raises(CnvaeError, match="training seed 1 .* on data seed 0"):
        positioning_table(rows, ["cnvae"], {OBJECT: "Mustard bottle"}, [OBJECT])


def test_grasping_table_of_the_2f85_reads_its_own_task():
    rows = trial_rows(7, task="grasping_2f85") + trial_rows(2, task="grasping")
    table = grasping_table(rows, {OBJECT: "Mustard bottle"}, [OBJECT], [], methods=["cnvae"], task="grasping_2f85",
                           method_titles={"cnvae": "CNVAE"})
    assert table[table["Object"] == "Known total"].iloc[0]["CNVAE: Successes"].startswith("7/10")


def test_table1_gets_a_row_per_data_seed_and_their_mean(parts):
    table = combined_table1(parts)
    mean = table[table["data_seed"].astype(str).str.startswith("mean")].iloc[0]
    # each data seed's first training seed: 0.990, 0.979, 0.968
    assert mean["abs_corr_x"] == pytest.approx(0.979) and mean["abs_corr_x_data_seed_std"] == pytest.approx(0.011)
    assert "(mean of 3 data seeds)" in correlation_markdown(table)


def test_data_seed_folders_and_bad_seed_lists():
    assert data_seeds_of((), 4) == (4,) and data_seeds_of((0, 2), 9) == (0, 2)
    assert data_run_dir(Path("runs/paper"), 0, 0) == Path("runs/paper")
    assert data_run_dir(Path("runs/paper"), 2, 0) == Path("runs/paper_seed2")
    for bad in ((1, 1), (0, -1)):
        with pytest.raises(CnvaeError):
            data_seeds_of(bad, 0)


def test_the_benchmark_refuses_a_repeated_data_seed_before_any_work(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["benchmark", "--profile", "smoke", "--data-seeds", "0,0", "--runs-dir", str(tmp_path)])
    assert exit_info.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert "--data-seeds" in error and "'0,0'" in error
    assert not any(tmp_path.iterdir())
