"""YCB assets: resolution order, verification, and the download path against a local HTTP server.

No test here reaches beyond 127.0.0.1: a guard makes any other connection fail the test.
"""
from __future__ import annotations

import functools
import hashlib
import http.server
import importlib
import io
import socket
import tarfile
import threading
from pathlib import Path

import pytest

from cnvae_suite.cli import main as cli_main
from cnvae_suite.errors import CnvaeError
from cnvae_suite.objects import assets

SHARED_YCB = Path(__file__).resolve().parents[2] / "shared" / "assets" / "ycb_sim"
TOP_DIR = f"YCB_sim-{assets.PINNED_COMMIT}"
FAKE_FILES = {
    "LICENSE": b"Apache License 2.0 (fake)\n",
    "meshes/001_fake.msh": bytes(range(256)) * 8,
    "textures/001_fake.png": b"\x89PNG fake texture bytes" * 50,
    "includes/body_001_fake.xml": b"<mujocoinclude/>\n",
}


@pytest.fixture(autouse=True)
def only_loopback_network(monkeypatch):
    """Fail any connection that is not to 127.0.0.1, and keep proxies out of the way."""
    real_connect = socket.socket.connect

    def guarded_connect(sock, address):
        host = address[0] if isinstance(address, tuple) else address
        if host not in ("127.0.0.1", "localhost"):
            raise AssertionError(f"test tried to reach {address!r}; only 127.0.0.1 is allowed")
        return real_connect(sock, address)

    monkeypatch.setattr(socket.socket, "connect", guarded_connect)
    for var in ("http_proxy", "https_proxy", "HTTP_PROXY", "HTTPS_PROXY", "all_proxy", "ALL_PROXY"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("no_proxy", "127.0.0.1,localhost")


@pytest.fixture
def fake_list(monkeypatch):
    """Make the fake file set the one the project expects."""
    sums = {path: hashlib.sha256(data).hexdigest() for path, data in FAKE_FILES.items()}
    monkeypatch.setattr(assets, "expected_sha256", lambda: dict(sums))
    return sums


@pytest.fixture
def isolated_env(monkeypatch, tmp_path):
    """No YCB env var, and a cache root inside tmp_path."""
    monkeypatch.delenv(assets.ENV_YCB_ROOT, raising=False)
    monkeypatch.setenv(assets.ENV_CACHE_DIR, str(tmp_path / "cache"))
    return tmp_path


def write_tree(root: Path, files: dict[str, bytes]) -> Path:
    for rel_path, data in files.items():
        (root / rel_path).parent.mkdir(parents=True, exist_ok=True)
        (root / rel_path).write_bytes(data)
    return root


def make_tarball(path: Path, files: dict[str, bytes], top: str = TOP_DIR, extra: dict[str, bytes] | None = None) -> Path:
    """A tar.gz laid out like GitHub's archive: everything under one `<repo>-<sha>/` folder."""
    with tarfile.open(path, "w:gz") as tar:
        folder = tarfile.TarInfo(top)
        folder.type = tarfile.DIRTYPE
        tar.addfile(folder)
        for name, data in {**files, **(extra or {})}.items():
            info = tarfile.TarInfo(name if name.startswith(("/", "..")) else f"{top}/{name}")
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    return path


class _CountingHandler(http.server.SimpleHTTPRequestHandler):
    requests: list[str] = []

    def do_GET(self):  # noqa: N802 (http.server's naming)
        type(self).requests.append(self.path)
        super().do_GET()

    def log_message(self, *args):  # keep test output quiet
        pass


@pytest.fixture
def http_server(tmp_path):
    """Serve tmp_path/'www' on 127.0.0.1; yields (base_url, www_folder, request_log)."""
    www = tmp_path / "www"
    www.mkdir()
    handler = type("Handler", (_CountingHandler,), {"requests": []})
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), functools.partial(handler, directory=str(www)))
    thread = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True)
    thread.start()
    try:
        yield f"http://127.0.0.1:{server.server_address[1]}", www, handler.requests
    finally:
        server.shutdown()
        server.server_close()


# ---- the shipped SHA256 list


def test_shipped_sha256_list_matches_the_shared_assets():
    if not SHARED_YCB.is_dir():
        pytest.skip(f"shared YCB folder {SHARED_YCB} is absent")
    shipped = assets.expected_sha256()
    assert shipped == assets.parse_sha256_list((SHARED_YCB / "SHA256SUMS").read_text())
    assert any(path.startswith("meshes/") for path in shipped) and "SHA256SUMS" not in shipped
    assert assets.verify_assets(SHARED_YCB) == []


# ---- resolution


def test_resolution_order_is_option_then_env_var_then_cache(fake_list, isolated_env, monkeypatch):
    option_root = write_tree(isolated_env / "option", FAKE_FILES)
    env_root = write_tree(isolated_env / "env", FAKE_FILES)
    cache_ycb = write_tree(assets.default_ycb_cache(), FAKE_FILES)
    assert assets.resolve_ycb_root() == cache_ycb.resolve()
    monkeypatch.setenv(assets.ENV_YCB_ROOT, str(env_root))
    assert assets.resolve_ycb_root() == env_root.resolve()
    assert assets.resolve_ycb_root(str(option_root)) == option_root.resolve()


def test_cache_root_honours_cnvae_cache_dir_then_xdg(monkeypatch, tmp_path):
    monkeypatch.delenv(assets.ENV_CACHE_DIR, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert assets.default_ycb_cache() == tmp_path / "xdg" / "cnvae_suite" / "ycb_sim"
    monkeypatch.delenv("XDG_CACHE_HOME")
    assert assets.cache_root() == Path.home() / ".cache" / "cnvae_suite"
    monkeypatch.setenv(assets.ENV_CACHE_DIR, str(tmp_path / "mine"))
    assert assets.cache_root() == tmp_path / "mine"


def test_missing_assets_name_the_file_and_the_fix(fake_list, isolated_env, monkeypatch):
    with pytest.raises(CnvaeError, match=r"assets fetch.*CNVAE_YCB_ROOT"):
        assets.resolve_ycb_root()  # empty cache
    root = write_tree(isolated_env / "partial", FAKE_FILES)
    (root / "textures/001_fake.png").unlink()
    monkeypatch.setenv(assets.ENV_YCB_ROOT, str(root))
    with pytest.raises(CnvaeError, match=r"lacks textures/001_fake.png; run `cnvae-suite assets fetch`"):
        assets.resolve_ycb_root()
    with pytest.raises(CnvaeError, match="does not exist"):
        assets.resolve_ycb_root(str(isolated_env / "nowhere"))


def test_verify_names_a_corrupt_file(fake_list, isolated_env):
    root = write_tree(isolated_env / "ycb", FAKE_FILES)
    assert assets.verify_assets(root) == []
    (root / "meshes/001_fake.msh").write_bytes(b"truncated")
    problems = assets.verify_assets(root)
    assert len(problems) == 1 and "meshes/001_fake.msh is corrupt" in problems[0]
    with pytest.raises(CnvaeError, match="001_fake.msh is corrupt"):
        assets.require_valid_assets(root)


def test_importing_downloads_nothing_and_creates_no_cache(isolated_env):
    importlib.reload(assets)  # the connect guard would fail a download; the cache must not appear
    assert not (isolated_env / "cache").exists()


# ---- download


def test_fetch_downloads_verifies_and_installs_atomically(fake_list, isolated_env, http_server, capsys):
    base_url, www, requests = http_server
    make_tarball(www / "ycb.tar.gz", FAKE_FILES, extra={"README.md": b"not listed", "figures/x.png": b"x"})
    installed = assets.fetch_assets(url=f"{base_url}/ycb.tar.gz", progress=False)
    assert installed == assets.default_ycb_cache().resolve()
    assert f"installed in {assets.default_ycb_cache()}" in capsys.readouterr().out
    assert assets.verify_assets(installed) == []
    assert not (installed / "README.md").exists() and not (installed / "figures").exists()  # only listed files
    assert assets.resolve_ycb_root() == installed
    leftovers = [p.name for p in installed.parent.iterdir() if p.name != installed.name]
    assert leftovers == []  # no temporary folders left behind

    assets.fetch_assets(url=f"{base_url}/ycb.tar.gz", progress=False)
    assert len(requests) == 1, "a verified install is not downloaded again"
    assets.fetch_assets(url=f"{base_url}/ycb.tar.gz", progress=False, force=True)
    assert len(requests) == 2


def test_fetch_rejects_a_corrupt_archive_file_and_installs_nothing(fake_list, isolated_env, http_server):
    base_url, www, _ = http_server
    corrupt = dict(FAKE_FILES, **{"textures/001_fake.png": b"bit rot"})
    make_tarball(www / "bad.tar.gz", corrupt)
    dest = isolated_env / "dest"
    with pytest.raises(CnvaeError, match=r"textures/001_fake.png in .* is corrupt"):
        assets.fetch_assets(dest=dest, url=f"{base_url}/bad.tar.gz", progress=False)
    assert not dest.exists()
    assert list(isolated_env.glob(".ycb_fetch.*")) == []


def test_fetch_names_a_file_missing_from_the_archive(fake_list, isolated_env, http_server):
    base_url, www, _ = http_server
    make_tarball(www / "short.tar.gz", {k: v for k, v in FAKE_FILES.items() if k != "LICENSE"})
    with pytest.raises(CnvaeError, match="lacks LICENSE"):
        assets.fetch_assets(dest=isolated_env / "dest", url=f"{base_url}/short.tar.gz", progress=False)


@pytest.mark.parametrize("member", ["../evil.txt", "/tmp/evil.txt", f"{TOP_DIR}/../../evil.txt"])
def test_fetch_refuses_unsafe_member_paths(fake_list, isolated_env, http_server, member):
    base_url, www, _ = http_server
    make_tarball(www / "evil.tar.gz", FAKE_FILES, extra={member: b"pwned"})
    with pytest.raises(CnvaeError, match="unsafe path"):
        assets.fetch_assets(dest=isolated_env / "dest", url=f"{base_url}/evil.tar.gz", progress=False)
    assert not (isolated_env / "evil.txt").exists() and not (isolated_env / "dest").exists()


def test_fetch_reports_an_unreachable_url(fake_list, isolated_env, http_server):
    base_url, _, _ = http_server
    with pytest.raises(CnvaeError, match=r"could not download .*/missing.tar.gz"):
        assets.fetch_assets(dest=isolated_env / "dest", url=f"{base_url}/missing.tar.gz", progress=False)


def test_fetch_replaces_a_broken_install(fake_list, isolated_env, http_server):
    base_url, www, _ = http_server
    make_tarball(www / "ycb.tar.gz", FAKE_FILES)
    dest = write_tree(isolated_env / "dest", FAKE_FILES)
    (dest / "LICENSE").write_bytes(b"damaged")
    assets.fetch_assets(dest=dest, url=f"{base_url}/ycb.tar.gz", progress=False)
    assert assets.verify_assets(dest) == []


# ---- command line


def test_cli_fetch_where_verify(fake_list, isolated_env, http_server, capsys):
    base_url, www, _ = http_server
    make_tarball(www / "ycb.tar.gz", FAKE_FILES)
    dest = isolated_env / "cli_dest"
    assert cli_main(["assets", "fetch", "--dest", str(dest), "--url", f"{base_url}/ycb.tar.gz"]) == 0
    assert str(dest) in capsys.readouterr().out
    assert cli_main(["assets", "where", "--ycb-root", str(dest)]) == 0
    assert capsys.readouterr().out.strip() == str(dest.resolve())
    assert cli_main(["assets", "verify", "--ycb-root", str(dest)]) == 0
    assert "ok:" in capsys.readouterr().out
    (dest / "LICENSE").write_bytes(b"damaged")
    assert cli_main(["assets", "verify", "--ycb-root", str(dest)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "LICENSE is corrupt" in err
    assert cli_main(["assets", "where"]) == 2  # nothing in the cache
    assert "assets fetch" in capsys.readouterr().err


@pytest.mark.parametrize("subcommand", [[], ["fetch"], ["verify"], ["where"]])
def test_cli_help(subcommand, capsys):
    with pytest.raises(SystemExit) as exit_info:
        cli_main(["assets", *subcommand, "--help"])
    assert exit_info.value.code == 0
    assert "usage: cnvae-suite assets" in capsys.readouterr().out


def test_the_network_guard_blocks_other_hosts():
    with pytest.raises(AssertionError, match="only 127.0.0.1"):
        socket.create_connection(("192.0.2.1", 80), timeout=0.1)  # TEST-NET-1, never routed
