"""Atomic file writes (a reader never sees a partly written output) and which outputs are ours.

Outputs get the permissions the umask gives a new file (0644 under the usual 022), so a run folder
on shared storage stays readable by the other users and nodes of a cluster.
"""
from __future__ import annotations

import contextlib
import dataclasses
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
    os.fchmod(fd, 0o666 & ~current_umask())  # mkstemp makes 0600; an output is a normal file
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.replace(tmp, target)
    finally:
        if tmp.exists():
            tmp.unlink()


def current_umask() -> int:
    """This process's umask (read by setting it and restoring it at once)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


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


# A results folder's record of the files cnvae-suite claimed there: a command adds its output
# names before it writes any of them, so a run killed half way (a table written, its sidecar not
# yet) still knows those files as its own, and a stranger's file of another name is still refused.
OUTPUTS_LEDGER = ".cnvae-suite-outputs.json"
LEDGER_FORMAT = "cnvae-suite outputs"


def claimed_outputs(folder: str | os.PathLike) -> set[str] | None:
    """The file names cnvae-suite claimed in ``folder``; None where it has no readable ledger."""
    try:
        data = json.loads((Path(folder) / OUTPUTS_LEDGER).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(data, dict) or data.get("format") != LEDGER_FORMAT or not isinstance(data.get("files"), list):
        return None
    return {name for name in data["files"] if isinstance(name, str)}


def claim_outputs(folder: str | os.PathLike, names: "list[str] | tuple[str, ...]") -> None:
    """Record ``names`` in ``folder``'s ledger as files cnvae-suite writes there (atomically).

    Inside an outputs_transaction (every command of the CLI), the claim is undone where the command
    then fails before it writes anything into ``folder``.
    """
    _remember_claim(Path(folder))
    files = sorted((claimed_outputs(folder) or set()) | set(names))
    write_json_atomic(Path(folder) / OUTPUTS_LEDGER, {"format": LEDGER_FORMAT, "files": files})


def is_sidecar_dir(folder: Path) -> bool:
    """Whether ``folder`` holds a results sidecar (JSON with a git_commit) that cnvae-suite wrote."""
    return any(_is_sidecar(sidecar) for sidecar in Path(folder).glob("*.json"))


def _is_sidecar(path: Path) -> bool:
    try:
        return "git_commit" in json.loads(path.read_text())
    except (OSError, ValueError, TypeError):
        return False


def guard_results(folder: str | os.PathLike, names: "list[str] | tuple[str, ...]", overwrite: bool) -> None:
    """Refuse to write result files ``names`` into ``folder`` over files that cnvae-suite did not write,
    then claim them (OUTPUTS_LEDGER) before any is written.

    A file is ours when the folder's ledger lists it, or when a sidecar of its own stem (table.json
    beside table.csv) is ours. A folder without a ledger (written before there was one) is ours as
    a whole when it holds one of our sidecars; its files are then claimed with the first ledger.
    """
    folder = Path(folder)
    claimed = claimed_outputs(folder) if folder.is_dir() else set()
    legacy_ours = claimed is None and folder.is_dir() and is_sidecar_dir(folder)

    def is_ours(path: Path) -> bool:
        return legacy_ours or path.name in (claimed or set()) or _is_sidecar(path.with_name(path.name.split(".")[0] + ".json"))

    for name in names:
        refuse_foreign_output(folder / name, is_ours, overwrite)
    adopted = [p.name for p in folder.iterdir() if p.is_file() and not p.name.startswith(".")] if legacy_ours else []
    claim_outputs(folder, [*names, *adopted])


# -- a failed command leaves no folder or ledger behind ------------------------------------------
# A command claims its outputs before it computes them (a missing checkpoint or an empty results
# folder is found later), so a failure used to leave a results folder holding only its ledger.
# cli.main() runs each command in an outputs_transaction: every claim records what its folder was
# (the folders the claim creates, the ledger and the entries it held), and where the command fails,
# each claim that nothing was written after is undone, the last first: the ledger as it was (or
# none), then the folders that claim created, where they are empty. A claim followed by any output
# stays (a run killed half way still knows its files as its own); nothing the command did not create
# is removed.


@dataclasses.dataclass(frozen=True)
class _Claim:
    folder: Path  # absolute
    created: tuple[Path, ...]  # the folder and the ancestors the claim created, deepest first
    ledger: bytes | None  # the ledger's bytes before the claim; None where there was none
    entries: dict[str, tuple[int, int, int]]  # the folder's entries but the ledger, before the claim


_CLAIMS: "list[_Claim] | None" = None  # this command's claims, while an outputs_transaction runs


def _folder_entries(folder: Path) -> dict[str, tuple[int, int, int]]:
    """(inode, mtime, size) of each entry of ``folder`` but the ledger: an atomic write or a new file changes it."""
    entries = {}
    try:
        with os.scandir(folder) as scan:
            for entry in scan:
                if entry.name != OUTPUTS_LEDGER:
                    st = entry.stat(follow_symlinks=False)
                    entries[entry.name] = (st.st_ino, st.st_mtime_ns, st.st_size)
    except (FileNotFoundError, NotADirectoryError):
        pass
    return entries


def _remember_claim(folder: Path) -> None:
    """Record what ``folder`` is before this command's first claim there (inside an outputs_transaction)."""
    folder = Path(os.path.abspath(folder))
    if _CLAIMS is None or any(claim.folder == folder for claim in _CLAIMS):
        return
    created, missing = [], folder
    while not missing.exists() and missing != missing.parent:
        created.append(missing)
        missing = missing.parent
    ledger = folder / OUTPUTS_LEDGER
    try:
        before = ledger.read_bytes() if not created else None
    except OSError:  # none (or the folder is a file: the claim itself says so)
        before = None
    _CLAIMS.append(_Claim(folder, tuple(created), before, _folder_entries(folder)))


def _undo_claim(claim: _Claim) -> None:
    if not claim.folder.is_dir() or _folder_entries(claim.folder) != claim.entries:
        return  # written into (or gone): its ledger now names outputs, keep it
    ledger = claim.folder / OUTPUTS_LEDGER
    if claim.ledger is None:
        with contextlib.suppress(FileNotFoundError):
            ledger.unlink()
    elif not ledger.is_file() or ledger.read_bytes() != claim.ledger:
        with atomic_path(ledger) as tmp:
            tmp.write_bytes(claim.ledger)
    for folder in claim.created:
        try:
            folder.rmdir()
        except OSError:  # not empty (or not ours to remove): keep it and the folders above it
            break


class OutputsTransaction:
    """The claims of one command (outputs_transaction); ``undo()`` undoes those nothing was written after."""

    def undo(self) -> None:
        claims = list(_CLAIMS or ())
        if _CLAIMS is not None:
            _CLAIMS.clear()
        for claim in reversed(claims):
            try:
                _undo_claim(claim)
            except OSError:  # undoing must never hide the command's own error
                pass


@contextlib.contextmanager
def outputs_transaction() -> Iterator[OutputsTransaction]:
    """Run one command: where the block raises, undo each of its claims (claim_outputs) that nothing was
    written after, so a failed command leaves no folder or ledger it made. A nested one joins the outer one."""
    global _CLAIMS
    transaction = OutputsTransaction()
    if _CLAIMS is not None:
        yield transaction
        return
    _CLAIMS = []
    try:
        yield transaction
    except BaseException:
        transaction.undo()
        raise
    finally:
        _CLAIMS = None


def write_png_atomic(figure, path: str | os.PathLike, dpi: int = 100) -> Path:
    """Save a matplotlib figure as PNG at `path` atomically, then close it."""
    import matplotlib.pyplot as plt

    with atomic_path(path) as tmp:
        figure.savefig(tmp, format="png", dpi=dpi)
    plt.close(figure)
    return Path(path)
