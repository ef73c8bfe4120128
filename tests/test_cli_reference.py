"""README's command table and docs/cli.md's flag tables are made from the parsers: they never drift from them."""
from __future__ import annotations

from pathlib import Path

import pytest

from cnvae_suite.cli.reference import BEGIN, END, command_table, commands, flag_tables, targets, with_block

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("name", ["README.md", "docs/cli.md"])
def test_the_generated_block_is_up_to_date(name):
    path = ROOT / name
    text = path.read_text()
    assert with_block(text, targets(ROOT)[path], name) == text, \
        f"{name} is out of date: run python -m cnvae_suite.cli.reference"


def test_every_command_is_in_the_table_and_every_flag_in_the_reference():
    lines = [line for line, _, _ in commands()]
    assert {"benchmark", "stress", "evaluate trials", "assets fetch", "score"} <= set(lines)
    table, reference = command_table(), flag_tables()
    assert all(f"`cnvae-suite {line}`" in table for line in lines)
    assert "| `--stress-seed STRESS_SEED` |" in reference and "| `--data-out DATA_OUT` |" in reference
    assert "(required)" in reference  # evaluate trials --manifest, collect --data-out, ...


def test_a_file_without_the_markers_is_named():
    with pytest.raises(ValueError, match="notes.md has no generated block"):
        with_block("plain text", "x", "notes.md")
    assert with_block(f"a\n{BEGIN}\nold\n{END}\nb", "new", "f") == f"a\n{BEGIN}\nnew\n{END}\nb"


def test_the_readme_object_example_is_a_valid_object(tmp_path):
    from cnvae_suite.objects.specs import load_object_specs

    text = (ROOT / "README.md").read_text()
    snippet = text.split("```toml\n", 1)[1].split("```", 1)[0]
    (tmp_path / "my_objects.toml").write_text(snippet)
    spec = load_object_specs([str(tmp_path / "my_objects.toml")]).get("red_block")
    assert spec.kind == "primitive" and spec.mass_kg == 0.2
