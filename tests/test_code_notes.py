"""Comments and docstrings say what the code does and why; what was measured, and at which commit, is in
docs/history.md. This test keeps commit hashes out of the code's comments and docstrings."""
from __future__ import annotations

import ast
import io
import re
import tokenize
import tomllib
from pathlib import Path

import setuptools

import cnvae_suite

CHECKOUT = Path(cnvae_suite.__file__).resolve().parents[1]
CODE_FOLDERS = ("cnvae_suite", "benchmarks", "research")
# A 7-12 character lowercase hex token with at least one digit and one letter, standing alone: what
# `git log --oneline` prints. "decade" has no digit, "1234567" no letter, "0x1f2e3d4" and "#a1b2c3" do
# not stand alone or are too short.
HEX_TOKEN = re.compile(r"(?<![0-9A-Za-z_#])(?=[0-9a-f]*[0-9])(?=[0-9a-f]*[a-f])[0-9a-f]{7,12}(?![0-9A-Za-z_])")
CITING = re.compile(r"\b(?:at|commits?|of|since|before|after)\s+$")


def docstring_positions(source: str) -> set[tuple[int, int]]:
    """(line, column) where each module, class and function docstring starts."""
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
                found.add((first.lineno, first.col_offset))
    return found


def notes(source: str) -> list[tuple[int, str]]:
    """(first line, text) of every docstring and every block of consecutive comment lines."""
    docstrings = docstring_positions(source)
    found: list[tuple[int, str]] = []
    block: list[tuple[int, str]] = []
    for token in tokenize.generate_tokens(io.StringIO(source).readline):
        if token.type == tokenize.COMMENT:
            if block and token.start[0] != block[-1][0] + 1:
                found.append((block[0][0], "\n".join(text for _, text in block)))
                block = []
            block.append((token.start[0], token.string))
        elif token.type == tokenize.STRING and token.start in docstrings:
            found.append((token.start[0], token.string))
    if block:
        found.append((block[0][0], "\n".join(text for _, text in block)))
    return sorted(found)


def cited_commits(source: str) -> list[tuple[int, str]]:
    """(line, hash) of each commit hash a comment or docstring cites: in parentheses, or after "at", "commit",
    "of", "since", "before" or "after"."""
    cited = []
    for first_line, text in notes(source):
        for match in HEX_TOKEN.finditer(text):
            before = text[:match.start()]
            in_parentheses = before.count("(") > before.count(")")
            if in_parentheses or CITING.search(before):
                cited.append((first_line + before.count("\n"), match.group()))
    return cited


def test_no_comment_or_docstring_cites_a_commit():
    cited = {f"{path.relative_to(CHECKOUT)}:{line}": commit
             for folder in CODE_FOLDERS for path in sorted((CHECKOUT / folder).rglob("*.py"))
             for line, commit in cited_commits(path.read_text())}
    assert not cited, ("comments and docstrings say what and why; move what was measured, with its commit, "
                       f"to docs/history.md: {cited}")


def test_the_check_finds_cited_commits_and_leaves_other_hex_alone():
    cited = ('"""Timed at 7c4f97f."""\n'
             "# at 3 seeds CNVAE grasped 900/900 (005f156)\n"
             "x = 1  # the ladder's epochs (results/ablation.*,\n"
             "# f78676e)\n"
             "def f():\n    \"\"\"As measured at commit 3677f45: fast.\"\"\"\n"
             "# the six methods of 18d61db took 127-235 s each\n")
    assert [commit for _, commit in cited_commits(cited)] == ["7c4f97f", "005f156", "f78676e", "3677f45", "18d61db"]
    assert [line for line, _ in cited_commits(cited)] == [1, 2, 4, 6, 7]
    left_alone = ('"""A decade of effaced deadbeef; 1234567 steps."""\n'
                  "# colour #a1b2c3d4 and 0x1f2e3d4c (a mask)\n"
                  "SHA = 'ab12cd34ef56'  # a data table's digest (not a note)\n"
                  "TABLE = {\"3c8ca79\": 1}\n"
                  "# the run's folder ab12cd34 is where it wrote\n")
    assert cited_commits(left_alone) == []


def test_research_and_the_scripts_stay_out_of_the_wheel():
    config = tomllib.loads((CHECKOUT / "pyproject.toml").read_text())
    include = config["tool"]["setuptools"]["packages"]["find"]["include"]
    packages = setuptools.find_namespace_packages(str(CHECKOUT), include=include)
    assert "cnvae_suite" in packages
    assert not [p for p in packages if p.split(".")[0] != "cnvae_suite"], packages
    assert {"fourdof_pixel_probe.py", "fourdof_height_in_pixels.py", "grasp_hang.py"} <= {
        p.name for p in (CHECKOUT / "research").glob("*.py")}
    assert not (CHECKOUT / "research" / "__init__.py").exists()
