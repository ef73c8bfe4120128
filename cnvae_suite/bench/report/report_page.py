"""results/index.html: one static page of everything in results/, opened from disk (no server).

`cnvae-suite report` writes it from the files in results/ only (a few seconds): the leaderboard (ranked
again from its sources) and its plot; a stress heat map (method x image-side factor, success within 10 mm, per level); every
result set of docs/results.md (results_doc.GROUPS: Tables I-III with the paper's numbers beside
ours, the automatic condition, paper_real, ablation, scaling, the stress summary and per-factor
curves, 4-DoF, quick), each with the command, seed and commit of its sidecar; the rollout GIFs.
Pictures are linked relative to the page. A small script marks the page once every picture has
loaded (``<body data-images="ok N">``, or ``broken: NAMES``), which the browser test reads.
"""
from __future__ import annotations

import html
from pathlib import Path
from typing import Any

import pandas as pd

from cnvae_suite.bench.report.leaderboard import (
    COMPACT_LEGEND,
    NOTE,
    compact_view,
    is_image_side,
    leaderboard_table,
    leaderboard_view,
)
from cnvae_suite.bench.report.results_doc import GROUPS, ResultSet, provenance, read_sidecar
from cnvae_suite.errors import CnvaeError
from cnvae_suite.io_utils import atomic_path, guard_results, write_text_atomic

PAGE = "index.html"
LEAD = ("The task: move a UR5e's eye-in-hand camera over a YCB object on a table to the pre-grasp pose a goal image "
        "shows, then grasp (Table III). Positioning succeeds within 70 mm (the paper's rule); the leaderboard also "
        "counts 5 and 10 mm, the precision a grasp needs. Methods are ranked first on clean positioning, then on the "
        "held-out test suite: 14 perturbations (table colours and textures, camouflage, shadows, lens effects, "
        "occlusion, compression) no training recipe saw, at levels set by image distance; the development suite's "
        "20 factors are shown beside it. Privileged methods, which read the object's true state (the oracles), rank "
        "in their own tier. Read the ranking with its intervals: a gap inside them is no gap. Under each suite's heat "
        "map: what the camera sees at each level of each factor, and per factor a method that fails beside one that "
        "succeeds on the same trial.")
COMMAND = "cnvae-suite report"
MAX_INLINE_ROWS = 30  # a longer table is linked (csv, md), not written into the page
DISPLAY_MAX_BYTES = 90_000  # a larger picture is shown through a smaller copy (PageMedia)
MEDIA_DIR = "page_media"
# Pictures the page links instead of showing (the heat maps show the per-factor curves' numbers), and
# the result sets whose pictures it only links (a second run of the same tables).
LINKED_PICTURES = ("stress_*.png", "positioning_error_over_steps.png")
LINKED_SETS = ("paper_real: ", "quick: ")
SUITE_PICTURES = ("frames.png", "rollouts.jpg")  # a stress suite's, shown with its heat map
CAPTIONS = {
    "frames.png": "What the camera sees: each factor's clean start view, then levels 1-4 of the same start.",
    "rollouts.jpg": "Why methods fail: per factor, one trial that the weakest image method at that level misses and "
                    "the strongest makes (cnvae-suite rollouts): start, middle and last view of each, with the "
                    "gripper's distance to the pre-grasp pose.",
    "leaderboard.png": "Per method, success within 10 mm: clean, on the test suite at levels 1-2, and on the "
                       "development suite at levels 1-2 (all factors, the unseen ones) and 3-4.",
    "positioning_error_over_steps.png": "Pre-grasp error over control steps per method (a wide strip: open it full size).",
    "fig3_traversal_nvae_table1.png": "Fig. 3, NVAE: which object the decoder draws across the latent space.",
    "fig3_traversal_cnvae_table1.png": "Fig. 3, CNVAE: the same under each condition; one object per panel is the "
                                       "paper's claim.",
}
STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1400px; padding: 0 1em; color: #222; }
h1 { margin-bottom: 0.2em; } h2 { border-bottom: 1px solid #ccc; margin-top: 2em; }
.provenance { color: #555; font-size: 0.85em; } .provenance code { background: #f3f3f3; padding: 0 0.2em; }
.scroll { overflow-x: auto; max-width: 100%; }
table { border-collapse: collapse; font-size: 0.8em; margin: 0.5em 0; }
th, td { border: 1px solid #ddd; padding: 0.2em 0.45em; text-align: right; white-space: nowrap; }
th { background: #f4f4f4; position: sticky; top: 0; } td:first-child, th:first-child { text-align: left; }
img { max-width: 100%; margin: 0.3em 0.6em 0.3em 0; border: 1px solid #eee; }
nav a { margin-right: 0.8em; }
figure { display: inline-block; margin: 0.4em 0.8em 0.4em 0; max-width: 100%; vertical-align: top; }
figure img { max-width: 100%; } figcaption { color: #444; font-size: 0.85em; max-width: 48em; }
.pictures figure, .pictures > a { display: inline-block; max-width: 46%; min-width: 240px; }
.pictures > a img { max-width: 100%; }
#leaderboard-table { font-size: 0.85em; } #leaderboard-table th { white-space: normal; vertical-align: bottom; }
#leaderboard-table td:nth-child(2), #leaderboard-table td:nth-child(3) { text-align: left; }
#leaderboard-table td:last-child { white-space: normal; text-align: left; max-width: 12em; }
.lead { max-width: 60em; line-height: 1.4; } .legend { color: #444; font-size: 0.85em; max-width: 80em; }
details { margin: 0.4em 0 0.8em; } summary { cursor: pointer; color: #225; }
table.heat { font-size: 0.72em; } table.heat th { white-space: normal; vertical-align: bottom; }
table.heat td, table.heat th { padding: 0.15em 0.25em; }
"""
CHECK_IMAGES = """
window.addEventListener("load", function () {
  var board = document.getElementById("leaderboard-table");
  if (board) {  // how far the ranking table runs past its box (0: every column in view)
    var box = board.parentElement;
    document.body.setAttribute("data-leaderboard-overflow", String(box.scrollWidth - box.clientWidth));
  }
  var figures = Array.prototype.slice.call(document.querySelectorAll("img.figure"));
  var widths = figures.filter(function (img) { return img.offsetParent !== null; }).map(function (img) {
    return Math.round(img.getBoundingClientRect().width); });
  document.body.setAttribute("data-figure-min-width", widths.length ? String(Math.min.apply(null, widths)) : "none");
  var images = Array.prototype.slice.call(document.images);
  var broken = images.filter(function (img) { return !(img.complete && img.naturalWidth > 0); });
  document.body.setAttribute("data-images", broken.length ? "broken: " + broken.map(function (img) {
    return img.getAttribute("src"); }).join(", ") : "ok " + images.length);
});
"""


def render_report(results_dir: Path, media: "PageMedia | None" = None) -> str:
    """The page's HTML, built from `results_dir` alone; CnvaeError naming a missing input.

    The leaderboard is ranked again from its sources (Tables II/III, the stress suite), so the page
    never shows a stale leaderboard.csv.
    """
    results_dir = Path(results_dir)
    if not results_dir.is_dir():
        raise CnvaeError(f"results folder {results_dir} does not exist; run a benchmark first or pass --results-dir")
    board, _ = leaderboard_table(results_dir)
    media = media or PageMedia(results_dir)
    sections = [("leaderboard", "Leaderboard", _leaderboard(results_dir, board, media))]
    for folder, anchor, title in (("stress_test", "test-map", "Test-suite heat map"),
                                  ("stress", "stress-map", "Development-suite heat map")):
        stress_csv = results_dir / folder / "stress_long.csv"
        if stress_csv.is_file():
            shown = [_picture(media, results_dir / folder / name) for name in SUITE_PICTURES
                     if (results_dir / folder / name).is_file()]
            sections.append((anchor, title, _heat_map(pd.read_csv(stress_csv)) + "".join(shown)))
    for heading, sets in GROUPS:
        shown = [spec for spec in sets if spec.sidecar != "leaderboard.json"]  # the first section shows it
        parts = [text for text in (_result_set(results_dir, spec, media) for spec in shown) if text]
        if parts:
            sections.append((_anchor(heading), html.escape(heading.replace("`", "")), "\n".join(parts)))
    gifs = sorted(results_dir.glob("trial_*.gif"))
    if gifs:
        sections.append(("rollouts", "Rollouts", "<p>One clean positioning trial per model, what the eye-in-hand camera "
                         "saw from the start until the method stopped.</p>"
                         + "".join(_picture(media, gif) for gif in gifs)))
    nav = " ".join(f'<a href="#{anchor}">{title}</a>' for anchor, title, _ in sections)
    body = "\n".join(f'<section id="{anchor}"><h2>{title}</h2>\n{content}\n</section>' for anchor, title, content in sections)
    return (f"<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>cnvae-suite results</title>"
            f"<style>{STYLE}</style></head>\n<body>\n<h1>cnvae-suite results</h1>\n<p class=\"lead\">{LEAD}</p>\n"
            f"<p class=\"provenance\">Generated by <code>{COMMAND}</code> from the files in <code>{html.escape(results_dir.name)}/"
            f"</code>; every section names the command, seed and commit that made it.</p>\n<nav>{nav}</nav>\n{body}\n"
            f"<script>{CHECK_IMAGES}</script>\n</body></html>\n")


def write_report(results_dir: Path, overwrite: bool = False) -> Path:
    """results_dir/index.html and the display copies of its large pictures (MEDIA_DIR), written atomically;
    returns the page's path."""
    media = PageMedia(Path(results_dir))
    text = render_report(Path(results_dir), media)
    media.write(overwrite)
    path = Path(results_dir) / PAGE
    write_text_atomic(path, text)
    return path


class PageMedia:
    """The pictures the page shows: one over DISPLAY_MAX_BYTES through a palette-PNG display copy in MEDIA_DIR
    (the page links the original), so that the page and its media stay small."""

    def __init__(self, results_dir: Path) -> None:
        self.results_dir = Path(results_dir)
        self.copies: dict[Path, Path] = {}

    def src(self, path: Path) -> str:
        """The file the page shows for `path`, relative to the page."""
        if path.stat().st_size <= DISPLAY_MAX_BYTES or path.suffix != ".png":  # GIF and JPEG are small already
            return path.relative_to(self.results_dir).as_posix()
        copy = self.results_dir / MEDIA_DIR / (path.relative_to(self.results_dir).with_suffix("").as_posix()
                                               .replace("/", "__") + ".png")
        self.copies[path] = copy
        return copy.relative_to(self.results_dir).as_posix()

    def write(self, overwrite: bool) -> None:
        """Write the display copies the page refers to (256 colours, no dithering)."""
        from PIL import Image

        if not self.copies:
            return
        guard_results(self.results_dir / MEDIA_DIR, [copy.name for copy in self.copies.values()], overwrite)
        for original, copy in self.copies.items():
            with Image.open(original) as image:
                shown = image.convert("RGB").quantize(256, dither=Image.Dither.NONE)
            with atomic_path(copy) as tmp:
                shown.save(tmp, format="PNG", optimize=True)


def _leaderboard(results_dir: Path, board: pd.DataFrame, media: "PageMedia") -> str:
    sidecar = results_dir / "leaderboard.json"
    parts = [_provenance(read_sidecar(sidecar)) if sidecar.is_file() else "",
             _table(compact_view(board), table_id="leaderboard-table"),
             f'<p class="legend">{html.escape(COMPACT_LEGEND)}</p>',
             _folded("Every column of the leaderboard, and how it ranks", _table(leaderboard_view(board))
                     + f'<p class="legend">{html.escape(NOTE)}</p>', results_dir, ("leaderboard.csv", "leaderboard.md",
                                                                                  "leaderboard.json"))]
    png = results_dir / "leaderboard.png"
    if png.is_file():
        parts.append(_picture(media, png))
    return "\n".join(parts)


def _folded(summary: str, content: str, results_dir: Path, files: tuple[str, ...] = ()) -> str:
    """`content` in a closed <details>, its summary naming the files it comes from (linked)."""
    links = _links(results_dir, files)
    return (f"<details><summary>{html.escape(summary)}{' (' + links + ')' if links else ''}</summary>\n"
            f"{content}\n</details>")


def _heat_map(long: pd.DataFrame) -> str:
    """Per level 1-4: method x image-side factor, success within 10 mm, coloured from red (0%) to green (100%)."""
    long = long[long["factor"].map(is_image_side) & (long["level"] > 0)]
    if long.empty:
        return "<p>No image-side factor in the stress run.</p>"
    methods = list(dict.fromkeys(long["method"]))
    factors = list(dict.fromkeys(long["factor"]))
    parts = ["<p>Success within 10 mm (%) per method and image-side factor; level 0 is 100% for most methods "
             "(see the stress summary below).</p>"]
    for level in sorted(set(long["level"])):
        cells = long[long["level"] == level].set_index(["method", "factor"])["rate_10mm"]
        head = "".join(f"<th>{html.escape(f).replace('_', '_<wbr>')}</th>" for f in factors)
        rows = []
        for method in methods:
            tds = []
            for factor in factors:
                rate = cells.get((method, factor))
                if rate is None or rate != rate:
                    tds.append("<td>-</td>")
                else:
                    tds.append(f'<td style="background: hsl({120 * float(rate):.0f}, 70%, 80%)">{100 * float(rate):.0f}</td>')
            rows.append(f"<tr><td>{html.escape(method)}</td>{''.join(tds)}</tr>")
        parts.append(f"<h3>Level {level}</h3><div class=\"scroll\"><table class=\"heat\"><tr><th>method</th>{head}</tr>"
                     f"{''.join(rows)}</table></div>")
    return "\n".join(parts)


def _result_set(results_dir: Path, spec: ResultSet, media: "PageMedia") -> str | None:
    """One result set: its title, provenance, table (its csv) and pictures; None when its files are missing."""
    sidecar_path, table_path = results_dir / spec.sidecar, results_dir / spec.table
    if not sidecar_path.is_file() or not table_path.is_file():
        return None
    csv = table_path.with_suffix(".csv")
    frame = pd.read_csv(csv) if csv.is_file() else None
    files = tuple(p.relative_to(results_dir).as_posix() for p in (csv, table_path, sidecar_path) if p.is_file())
    if frame is not None and (len(frame) > MAX_INLINE_ROWS or spec.title.startswith(LINKED_SETS)):
        folded = f"<p>The table: {len(frame)} rows, in {_links(results_dir, files)}.</p>"
    else:
        table = _table(frame) if frame is not None else f"<pre>{html.escape(table_path.read_text())}</pre>"
        folded = _folded(f"Show {f'{len(frame)} rows' if frame is not None else 'the table'}", table, results_dir, files)
    pictures = sorted({p for pattern in spec.pictures for p in sidecar_path.parent.glob(pattern) if p.is_file()})
    pictures = [p for p in pictures if p.name not in SUITE_PICTURES]  # shown with the suite's heat map
    linked = [p for p in pictures if spec.title.startswith(LINKED_SETS) or any(p.match(g) for g in LINKED_PICTURES)]
    shown = "".join(_picture(media, p) for p in pictures if p not in linked)
    links = (f'<p class="legend">Pictures: {_links(results_dir, tuple(p.relative_to(results_dir).as_posix() for p in linked))}'
             "</p>" if linked else "")
    return (f"<h3>{html.escape(spec.title.replace('`', ''))}</h3>\n{_provenance(read_sidecar(sidecar_path))}\n"
            f"{folded}\n" + (f'<div class="pictures">{shown}</div>' if shown else "") + links)


def _provenance(sidecar: dict[str, Any]) -> str:
    facts = {key: html.escape(value) if value else value for key, value in provenance(sidecar).items()}
    dirty = f", git_dirty {facts['git_dirty']}" if facts["git_dirty"] else ""
    wall = f"; {facts['wall_time']}" if facts["wall_time"] else ""
    return (f'<p class="provenance">Command <code>{facts["command"]}</code>; seed {facts["seeds"]}; '
            f'commit <code>{facts["commit"] or "not recorded"}</code>{dirty}{wall}</p>')


def _table(frame: pd.DataFrame, table_id: str | None = None) -> str:
    """`frame` as an HTML table, floats to 3 significant digits (numbers in text cells as they were written)."""
    markup = frame.to_html(index=False, na_rep="", border=0, table_id=table_id, escape=True,
                           float_format=lambda value: f"{value:.3g}")
    return f'<div class="scroll">{markup}</div>'


def _links(results_dir: Path, files: tuple[str, ...]) -> str:
    """Links to `files` (relative to the page), named by their file names."""
    return ", ".join(f'<a href="{html.escape(name, quote=True)}">{html.escape(Path(name).name)}</a>'
                     for name in files if (results_dir / name).is_file())


def _picture(media: "PageMedia", path: Path) -> str:
    """A figure with its caption (CAPTIONS by file name, else none), linked to its full-size file."""
    full = html.escape(path.relative_to(media.results_dir).as_posix(), quote=True)
    src = html.escape(media.src(path), quote=True)
    image = f'<a href="{full}"><img class="figure" src="{src}" alt="{html.escape(path.name, quote=True)}" loading="eager"></a>'
    caption = CAPTIONS.get(path.name)
    return f"<figure>{image}<figcaption>{html.escape(caption)}</figcaption></figure>" if caption else image


def _anchor(heading: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in heading.lower()).strip("-")
