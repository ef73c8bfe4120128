"""Atomic file writes: a reader never sees a partly written output."""
from __future__ import annotations

import contextlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator

from cnvae_suite.errors import CnvaeError


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside `path`; rename it onto `path` only if the block succeeds."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text_atomic(path: str | os.PathLike, text: str) -> None:
    """Write `text` to `path` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_json_atomic(path: str | os.PathLike, data: Any) -> None:
    """Write `data` as indented JSON to `path` atomically."""
    write_text_atomic(path, json.dumps(data, indent=2, sort_keys=True, default=str) + "\n")


def refuse_foreign_output(path: str | os.PathLike, is_ours: Callable[[Path], bool], overwrite: bool, flag: str = "--overwrite") -> None:
    """CnvaeError if ``path`` exists, is not an output cnvae-suite wrote (``is_ours``) and ``overwrite`` is off.

    Commands call this for each output before writing: they replace or resume their own outputs,
    never a file or folder somebody else put there.
    """
    target = Path(path)
    if overwrite or not target.exists() or is_ours(target):
        return
    kind = "folder" if target.is_dir() else "file"
    raise CnvaeError(f"{target} is an existing {kind} that cnvae-suite did not write; move it away or pass {flag} to replace it")


def is_sidecar_dir(folder: Path) -> bool:
    """Whether ``folder`` holds a results sidecar (JSON with a git_commit) that cnvae-suite wrote."""
    for sidecar in Path(folder).glob("*.json"):
        try:
            if "git_commit" in json.loads(sidecar.read_text()):
                return True
        except (OSError, ValueError):
            continue
    return False


def guard_results(folder: str | os.PathLike, names: "list[str] | tuple[str, ...]", overwrite: bool) -> None:
    """Refuse to write result files ``names`` into ``folder`` over files that cnvae-suite did not write
    (a results folder is ours when it holds one of our sidecars)."""
    folder = Path(folder)
    ours = is_sidecar_dir(folder) if folder.is_dir() else False
    for name in names:
        refuse_foreign_output(folder / name, lambda _path: ours, overwrite)


def write_png_atomic(figure, path: str | os.PathLike, dpi: int = 100) -> Path:
    """Save a matplotlib figure as PNG at `path` atomically, then close it."""
    import matplotlib.pyplot as plt

    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png", dpi=dpi)
    plt.close(figure)
    return Path(path)
