"""YCB asset resolution, verification and download (the YCB_sim meshes and textures).

The project never ships meshes or textures: it reads them from a folder the user points to,
or downloads the pinned YCB_sim archive into its own cache. Where a folder comes from, in order:
the explicit option (`--ycb-root` / keyword), the env var `CNVAE_YCB_ROOT`, then the user cache
`<cache root>/ycb_sim`. Nothing here touches the network unless `fetch_assets` is called.
"""
from __future__ import annotations

import hashlib
import importlib.resources
import os
import shutil
import tarfile
import tempfile
import urllib.error
import urllib.request
from pathlib import Path, PurePosixPath

from cnvae_suite.errors import CnvaeError

PINNED_COMMIT = "57546b87f4724c947eadd4241a7892473febb88d"
PINNED_URL = f"https://github.com/vikashplus/YCB_sim/archive/{PINNED_COMMIT}.tar.gz"
SHA256_LIST_RESOURCE = "ycb_sha256sums.txt"  # copy of shared/assets/ycb_sim/SHA256SUMS
ENV_YCB_ROOT = "CNVAE_YCB_ROOT"
ENV_CACHE_DIR = "CNVAE_CACHE_DIR"
FETCH_HINT = f"run `cnvae-suite assets fetch` or set {ENV_YCB_ROOT} to a YCB_sim folder"
_CHUNK_BYTES = 1 << 20


def cache_root() -> Path:
    """The project's cache folder: $CNVAE_CACHE_DIR, else $XDG_CACHE_HOME/cnvae_suite, else ~/.cache/cnvae_suite."""
    explicit = os.environ.get(ENV_CACHE_DIR)
    if explicit:
        return Path(explicit).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "cnvae_suite"


def default_ycb_cache() -> Path:
    """Where `fetch_assets` installs YCB_sim by default."""
    return cache_root() / "ycb_sim"


def expected_sha256() -> dict[str, str]:
    """Relative POSIX path -> SHA256 hex of every file the project needs from YCB_sim."""
    text = importlib.resources.files("cnvae_suite.objects").joinpath(SHA256_LIST_RESOURCE).read_text()
    return parse_sha256_list(text)


def parse_sha256_list(text: str) -> dict[str, str]:
    """Parse `sha256sum` output ("<hex>  ./path" per line) into {path: hex}."""
    sums: dict[str, str] = {}
    for line_number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        parts = line.split(maxsplit=1)
        if len(parts) != 2 or len(parts[0]) != 64:
            raise CnvaeError(f"SHA256 list line {line_number} is not '<sha256>  <path>': {line!r}")
        digest, name = parts
        name = name.strip().lstrip("*")
        sums[str(PurePosixPath(name.removeprefix("./")))] = digest.lower()
    return sums


def resolve_ycb_root(option: str | os.PathLike | None = None) -> Path:
    """The YCB_sim folder to use: `option`, else $CNVAE_YCB_ROOT, else the user cache.

    Checks cheaply (existence, non-empty) that every listed file is there; `verify_assets`
    does the full SHA256 check. Raises CnvaeError naming the missing file and the fix.
    """
    if option is not None and str(option) != "":
        root, origin = Path(option).expanduser(), "--ycb-root"
    elif os.environ.get(ENV_YCB_ROOT):
        root, origin = Path(os.environ[ENV_YCB_ROOT]).expanduser(), ENV_YCB_ROOT
    else:
        root, origin = default_ycb_cache(), "the user cache"
    if not root.is_dir():
        if origin == "the user cache":
            raise CnvaeError(f"YCB assets not found: {root} does not exist; {FETCH_HINT}")
        raise CnvaeError(f"YCB folder {root} (from {origin}) does not exist; {FETCH_HINT}")
    for rel_path in expected_sha256():
        path = root / rel_path
        if not path.is_file() or path.stat().st_size == 0:
            raise CnvaeError(
                f"YCB folder {root} (from {origin}) lacks {rel_path}; {FETCH_HINT}"
            )
    return root.resolve()


def sha256_of_file(path: Path) -> str:
    """Hex SHA256 of a file, read in chunks."""
    digest = hashlib.sha256()
    with open(path, "rb") as stream:
        for chunk in iter(lambda: stream.read(_CHUNK_BYTES), b""):
            digest.update(chunk)
    return digest.hexdigest()


def verify_assets(root: str | os.PathLike) -> list[str]:
    """Check every listed file of `root` against its SHA256; return one sentence per problem."""
    root = Path(root).expanduser()
    if not root.is_dir():
        return [f"{root} is not a folder; {FETCH_HINT}"]
    problems = []
    for rel_path, digest in expected_sha256().items():
        path = root / rel_path
        if not path.is_file():
            problems.append(f"{path} is missing; {FETCH_HINT}")
        elif sha256_of_file(path) != digest:
            problems.append(f"{path} is corrupt (SHA256 differs from the pinned list); {FETCH_HINT} again")
    return problems


def require_valid_assets(root: str | os.PathLike) -> Path:
    """`verify_assets`, raising CnvaeError on the first problem (and saying how many there are)."""
    problems = verify_assets(root)
    if problems:
        more = f" (and {len(problems) - 1} more problems)" if len(problems) > 1 else ""
        raise CnvaeError(problems[0] + more)
    return Path(root).expanduser().resolve()


def fetch_assets(
    dest: str | os.PathLike | None = None,
    url: str = PINNED_URL,
    *,
    force: bool = False,
    progress: bool = True,
    timeout_s: float = 60.0,
) -> Path:
    """Download the YCB_sim archive from `url`, keep only the listed files, verify, install at `dest`.

    `dest` defaults to the user cache. An existing folder that already verifies is kept unless
    `force`. The install is atomic: files are extracted into a temporary sibling folder that is
    renamed onto `dest` only once every file has verified. Returns the installed folder.
    """
    dest_path = Path(dest).expanduser() if dest else default_ycb_cache()
    if dest_path.is_dir() and not force and not verify_assets(dest_path):
        print(f"YCB assets already present and verified in {dest_path}")
        return dest_path.resolve()
    dest_path.parent.mkdir(parents=True, exist_ok=True)
    expected = expected_sha256()
    with tempfile.TemporaryDirectory(prefix=".ycb_fetch.", dir=dest_path.parent) as work:
        archive = Path(work) / "archive.tar.gz"
        _download(url, archive, progress=progress, timeout_s=timeout_s)
        staging = Path(work) / "ycb_sim"
        _extract_listed(archive, staging, expected, url)
        (staging / "SOURCE.txt").write_text(f"downloaded from {url}\n")
        _install_folder(staging, dest_path, Path(work))
    print(f"YCB assets ({len(expected)} files) installed in {dest_path}")
    if os.environ.get(ENV_YCB_ROOT) and Path(os.environ[ENV_YCB_ROOT]).expanduser().resolve() != dest_path.resolve():
        print(f"note: {ENV_YCB_ROOT}={os.environ[ENV_YCB_ROOT]} is set and is used instead of this folder")
    return dest_path.resolve()


def _download(url: str, target: Path, *, progress: bool, timeout_s: float) -> None:
    """Stream `url` into `target` with a tqdm progress bar; network failures become CnvaeError."""
    from tqdm import tqdm  # imported here: only a fetch needs it

    try:
        with urllib.request.urlopen(url, timeout=timeout_s) as response, open(target, "wb") as out:
            total = int(response.headers.get("Content-Length") or 0) or None
            with tqdm(total=total, unit="B", unit_scale=True, desc="YCB_sim", disable=not progress) as bar:
                for chunk in iter(lambda: response.read(_CHUNK_BYTES), b""):
                    out.write(chunk)
                    bar.update(len(chunk))
    except (urllib.error.URLError, OSError, ValueError) as exc:
        reason = getattr(exc, "reason", exc)
        raise CnvaeError(
            f"could not download {url}: {reason}; check the connection or the --url, or download "
            f"the archive yourself and set {ENV_YCB_ROOT} to its unpacked folder"
        ) from exc


def _archive_relative_path(member_name: str) -> str | None:
    """Path inside the archive's top folder (`YCB_sim-<sha>/`), or None for the top folder itself.

    Rejects absolute paths and `..` components, which a safe extraction must never follow.
    """
    path = PurePosixPath(member_name)
    if path.is_absolute() or ".." in path.parts:
        raise CnvaeError(f"archive member {member_name!r} has an unsafe path (absolute or '..'); refusing to extract")
    parts = [part for part in path.parts if part not in (".", "")]
    if len(parts) <= 1:
        return None
    return str(PurePosixPath(*parts[1:]))


def _extract_listed(archive: Path, staging: Path, expected: dict[str, str], url: str) -> None:
    """Write the listed regular files of `archive` under `staging`, checking each SHA256 while writing."""
    found: set[str] = set()
    try:
        with tarfile.open(archive, "r:*") as tar:
            for member in tar:
                rel_path = _archive_relative_path(member.name)
                if rel_path not in expected:
                    continue  # the archive holds many more files than the project needs
                if not member.isfile():
                    raise CnvaeError(f"archive member {member.name!r} from {url} is not a regular file")
                target = staging / rel_path
                target.parent.mkdir(parents=True, exist_ok=True)
                digest = hashlib.sha256()
                source = tar.extractfile(member)
                with source, open(target, "wb") as out:
                    for chunk in iter(lambda: source.read(_CHUNK_BYTES), b""):
                        digest.update(chunk)
                        out.write(chunk)
                if digest.hexdigest() != expected[rel_path]:
                    raise CnvaeError(
                        f"{rel_path} in {url} is corrupt (SHA256 differs from the pinned list); "
                        f"retry `cnvae-suite assets fetch`, or check that --url points to commit {PINNED_COMMIT}"
                    )
                found.add(rel_path)
    except tarfile.TarError as exc:
        raise CnvaeError(f"{url} is not a readable tar.gz archive ({exc}); check the --url") from exc
    missing = sorted(set(expected) - found)
    if missing:
        raise CnvaeError(
            f"the archive from {url} lacks {missing[0]} ({len(missing)} listed files missing); "
            f"check that --url points to YCB_sim commit {PINNED_COMMIT}"
        )


def _install_folder(staging: Path, dest: Path, work: Path) -> None:
    """Rename `staging` onto `dest`, moving an old `dest` aside first so no reader sees a half folder."""
    old = None
    if dest.exists():
        old = work / "previous"
        os.replace(dest, old)
    try:
        os.replace(staging, dest)
    except OSError:
        if old is not None and not dest.exists():
            os.replace(old, dest)  # put the previous install back
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
