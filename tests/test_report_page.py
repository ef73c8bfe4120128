"""results/index.html: built from a results folder alone, and checked in a real (headless) browser."""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import matplotlib.image
import numpy as np
import pytest
from test_leaderboard import METHODS, results  # noqa: F401  (the fixture: a results folder with tables and a stress run)

from cnvae_suite.bench.report.leaderboard import write_leaderboard
from cnvae_suite.bench.report.report_page import render_report, write_report
from cnvae_suite.errors import CnvaeError

ROOT = Path(__file__).resolve().parents[1]
PAGE_BUDGET_BYTES = 1_500_000  # the page with every picture it shows
CHROMIUM = next((shutil.which(name) for name in ("chromium", "chromium-browser", "google-chrome") if shutil.which(name)), None)


@pytest.fixture
def page(results):  # noqa: F811  (the imported fixture)
    write_leaderboard(results, ["cnvae-suite", "leaderboard"])  # its plot is a picture of the page
    return write_report(results)


def test_the_page_has_the_leaderboard_the_heat_map_and_every_picture(page, results):  # noqa: F811
    text = page.read_text()
    board = text[text.index('id="leaderboard-table"'):]
    board = board[:board.index("</table>")]
    assert board.count("<tr") == 1 + len(METHODS)  # the header and a row per method
    assert "Development-suite heat map" in text and "hsl(" in text and "camera_tilt" in text
    sources = re.findall(r'<img [^>]*src="([^"]+)"', text)
    assert "leaderboard.png" in sources and all((results / src).is_file() for src in sources)
    (results / "stress" / "stress_long.csv").unlink()
    with pytest.raises(CnvaeError, match="stress_long.csv, which does not exist"):
        render_report(results)


@pytest.fixture(params=["made here", "shipped"])
def any_page(request, tmp_path):
    """A page made from the test's results folder, and the shipped results/index.html."""
    return request.getfixturevalue("page") if request.param == "made here" else ROOT / "results" / "index.html"


@pytest.mark.skipif(CHROMIUM is None, reason="no headless Chromium (.ci/run installs Debian's chromium)")
def test_the_page_loads_in_a_browser_with_no_console_error_and_every_image_resolves(any_page, tmp_path):
    page = any_page
    flags = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr", "--v=0",
             "--virtual-time-budget=5000", "--window-size=1280,2000", "--hide-scrollbars"]
    dom = subprocess.run([*flags, "--dump-dom", page.as_uri()], capture_output=True, text=True, timeout=120)
    assert dom.returncode == 0, dom.stderr[-2000:]
    assert not [line for line in dom.stderr.splitlines() if ":CONSOLE" in line], dom.stderr[-2000:]
    found = re.search(r'data-images="([^"]*)"', dom.stdout)
    assert found and re.fullmatch(r"ok [1-9]\d*", found.group(1)), found and found.group(1)
    # at 1280 px every ranking column is in view, and every figure shown is at least 200 px wide
    assert re.search(r'data-leaderboard-overflow="0"', dom.stdout), re.findall(r'data-leaderboard-overflow="[^"]*"', dom.stdout)
    widths = re.search(r'data-figure-min-width="(\d+)"', dom.stdout)
    assert widths and int(widths.group(1)) >= 200, widths and widths.group(0)
    assert dom.stdout.count("<tr") >= 1 + len(METHODS)
    shot = tmp_path / "page.png"  # at 1280x2000: the lead, then the whole leaderboard
    done = subprocess.run([*flags, f"--screenshot={shot}", page.as_uri()], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and shot.is_file(), done.stderr[-2000:]
    pixels = matplotlib.image.imread(shot)
    assert pixels.std() > 0.05 and (pixels[..., :3] < 0.5).mean() > 0.01  # not blank: text and tables drawn


def page_bytes(page: Path) -> int:
    """The page's size with every picture it shows (each file once)."""
    text = page.read_text()
    sources = set(re.findall(r'<img [^>]*src="([^"]+)"', text))
    return len(text.encode()) + sum((page.parent / src).stat().st_size for src in sources)


def test_the_shipped_page_shows_every_suite_its_frames_and_rollouts_within_its_budget():
    page = ROOT / "results" / "index.html"
    text = page.read_text()
    sources = set(re.findall(r'<img [^>]*src="([^"]+)"', text))
    assert all((page.parent / src).is_file() for src in sources)
    for suite in ("stress", "stress_test"):
        assert f"{suite}/rollouts.jpg" in sources and any(src.endswith(f"{suite}__frames.png") or
                                                          src == f"{suite}/frames.png" for src in sources)
    assert page_bytes(page) < PAGE_BUDGET_BYTES, page_bytes(page)


def test_a_large_picture_is_shown_through_a_smaller_copy_linked_to_its_original(page, results):  # noqa: F811
    from PIL import Image

    big = results / "stress" / "frames.png"
    Image.fromarray(np.random.default_rng(0).integers(0, 255, (400, 400, 3), dtype=np.uint8)).save(big)
    write_report(results, overwrite=True)
    text = page.read_text()
    assert 'src="page_media/stress__frames.png"' in text and 'href="stress/frames.png"' in text
    assert (results / "page_media" / "stress__frames.png").is_file()
    assert page_bytes(page) < PAGE_BUDGET_BYTES
