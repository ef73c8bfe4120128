"""Commands refuse to overwrite what they did not write; --overwrite replaces it."""
from __future__ import annotations

from conftest import needs_ycb

from cnvae_suite.cli import main

pytestmark = needs_ycb


def test_collect_refuses_to_overwrite_an_unrelated_file(tmp_path, capsys):
    out = tmp_path / "notes.txt"
    out.write_text("mine\n")
    args = ["collect", "--data-out", str(out), "--objects", "tomato_soup_can", "--episodes", "1", "--steps", "2",
            "--workers", "1", "--no-progress"]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert "did not write" in err and "--overwrite" in err and len(err.splitlines()) == 1
    assert out.read_text() == "mine\n"
    assert main([*args, "--overwrite"]) == 0
    assert out.read_bytes()[:8] == b"\x89HDF\r\n\x1a\n"
    assert main(args) == 0  # its own, finished output: nothing to do
    assert "already" in capsys.readouterr().out


def test_train_refuses_a_folder_with_other_files(tmp_path, capsys):
    out = tmp_path / "model"
    out.mkdir()
    (out / "thesis.tex").write_text("mine")
    data = tmp_path / "data.hdf5"
    data.write_bytes(b"not read: the output folder is checked first")
    assert main(["train", "--data", str(data), "--model-out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "did not write" in err and "thesis.tex" not in err and str(out) in err
