"""The paper's report as a person sees it: opened in headless Chromium (where installed),
on a laptop's window and a phone's."""

import html
import json
import re
import shutil
import subprocess

import pytest
import xarray as xr

from absynth.report import page

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
WINDOWS = {"laptop": (1280, 800), "phone": (390, 844)}  # px
# First in <head>: every console error, uncaught exception and rejected promise of the
# page, kept on <html> where --dump-dom shows it.
ERRORS = """
<script>
(() => {
  const seen = [];
  const keep = m => {
    seen.push(String(m).slice(0, 300));
    document.documentElement.setAttribute('data-errors', JSON.stringify(seen));
  };
  document.documentElement.setAttribute('data-errors', '[]');
  const error = console.error.bind(console);
  console.error = (...a) => { keep(a.join(' ')); error(...a); };
  const what = e => e.message || ('failed to load ' + (e.target.src || e.target.href));
  window.addEventListener('error', e => keep(what(e)), true);
  window.addEventListener('unhandledrejection', e => keep('unhandled rejection: ' + e.reason));
})();
</script>
"""
CHECK = """
<script>
window.addEventListener('load', () => {
  const images = [...document.images];
  const right = e => e.getBoundingClientRect().right;
  document.body.setAttribute('data-check', JSON.stringify({
    images: images.length,
    broken: images.filter(i => !i.complete || i.naturalWidth === 0).map(i => i.getAttribute('src')),
    scroll_width: document.documentElement.scrollWidth,
    inner_width: window.innerWidth,
    overflowing: [...document.querySelectorAll('body *')]
      .filter(e => !e.closest('.scroll') && right(e) > window.innerWidth + 1)
      .map(e => e.tagName).slice(0, 5),
    viewport: !!document.querySelector('meta[name=viewport]'),
    headline_bottom: document.querySelector('.headline').getBoundingClientRect().bottom,
    summary: [...document.querySelectorAll('#summary ~ .scroll table')].slice(0, 1)
      .flatMap(t => [...t.rows].map(r => [...r.cells].map(c => c.textContent))),
    tables: document.querySelectorAll('section.claims table').length,
    verdicts: [...document.querySelectorAll('strong[class^=verdict-]')].map(e => e.className),
  }));
});
</script>
"""


def open_in_chromium(page_path, width, height, inject_end=""):
    """The page as headless Chromium leaves it, through a probe copy beside it (so its
    relative links resolve) with ERRORS first in its head; returns (DOM, errors)."""
    text = page_path.read_text()
    head = re.search(r"<head[^>]*>", text)
    assert head, "the page has no <head>"
    text = text[: head.end()] + ERRORS + text[head.end() :]
    probe = page_path.with_name(f"_browser_check_{width}_{page_path.name}")
    probe.write_text(text.replace("</body>", inject_end + "</body>"))
    try:
        r = subprocess.run(
            [
                CHROMIUM,
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                f"--window-size={width},{height}",
                "--virtual-time-budget=20000",
                "--dump-dom",
                probe.as_uri(),
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
    finally:
        probe.unlink()
    found = re.search(r'data-errors="([^"]*)"', r.stdout)
    assert found, "the page never ran its first script: " + r.stderr[-2000:]
    return r.stdout, json.loads(html.unescape(found.group(1)))


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium here (Debian: apt install chromium)")
@pytest.mark.parametrize("window", WINDOWS)
def test_the_paper_report_renders_its_claims_and_fits_the_page(paper_run, window):
    width, height = WINDOWS[window]
    index = page.write(paper_run, render=False)
    dom, errors = open_in_chromium(index, width, height, inject_end=CHECK)
    assert errors == [], errors  # nothing on the console
    marker = 'data-check="'
    assert marker in dom, dom[-2000:]
    check = json.loads(html.unescape(dom.split(marker, 1)[1].split('"', 1)[0]))
    assert check["viewport"], "no viewport meta tag: phones would zoom the page out"
    assert check["images"] > 5 and check["broken"] == [], check
    assert check["scroll_width"] <= check["inner_width"], check  # nothing runs off the right
    assert check["overflowing"] == [], check  # (wide tables scroll in their own box)
    assert check["tables"] >= 4  # identification, modes, per mode, claims: HTML tables
    if window == "laptop":  # the verdict count is the first thing seen, without scrolling
        assert check["headline_bottom"] <= height, check["headline_bottom"]
    from absynth.study.config import experiment_file

    claims = experiment_file.load(experiment_file.seed("healthy")).claims  # the paper's, every kind
    assert len(check["verdicts"]) == len(claims) and "verdict-ok" in check["verdicts"]
    # Three numbers the page shows are metrics.nc's own (each mode's mean, 4 digits)
    head, *rows = check["summary"]
    by_metric = {row[0]: row for row in rows}
    with xr.open_dataset(paper_run / "metrics.nc", engine="scipy") as ds:
        for metric, mode in (
            ("peak_hand_speed", "mode 1"),
            ("constraint_residual", "mode 3"),
            ("cuff_force_wrist", "mode 4"),
        ):
            shown = float(by_metric[metric][head.index(mode)])
            want = float(ds[metric].sel(mode=mode).mean(skipna=True))
            assert shown == pytest.approx(want, rel=5e-4), (metric, mode, shown, want)


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium here (Debian: apt install chromium)")
def test_the_interactive_view_renders_offline(tmp_path):
    """explore.html, opened from disk with no network, draws its charts (Vega's SVG)
    and shows no error."""
    from test_report import synthetic_sweep

    from absynth.report import explore

    path = tmp_path / "explore.html"
    assert explore.write(synthetic_sweep(tmp_path / "s"), path, "synthetic")
    dom, errors = open_in_chromium(path, 1280, 900)
    assert errors == [], errors  # nothing on the console
    canvas = re.search(r'<(?:svg|canvas)[^>]*class="marks" width="(\d+)" height="(\d+)"', dom)
    assert canvas, dom[-2000:]  # vega-embed drew its view (an error draws none)
    assert int(canvas.group(1)) > 600 and int(canvas.group(2)) > 400, canvas.group(0)


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium here (Debian: apt install chromium)")
def test_the_console_check_sees_an_error_and_a_missing_file(tmp_path):
    """The console check can fail: a throwing script, a console.error and a missing
    image are each reported."""
    bad = tmp_path / "bad.html"
    bad.write_text(
        "<html><head><title>x</title></head><body><img src='missing.png'>"
        "<script>console.error('said'); throw new Error('boom')</script></body></html>"
    )
    _, errors = open_in_chromium(bad, 800, 600)
    text = " ".join(errors)
    assert "boom" in text and "said" in text and "missing.png" in text, errors
