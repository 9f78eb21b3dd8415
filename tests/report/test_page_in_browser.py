"""The paper's report as a person sees it: opened in headless Chromium (where installed)."""

import html
import json
import shutil
import subprocess

import pytest

from absynth.report import page

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")
WIDTH = 1280  # px, a laptop's browser window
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
      .filter(e => right(e) > window.innerWidth + 1).map(e => e.tagName).slice(0, 5),
    tables: document.querySelectorAll('section.claims table').length,
    verdicts: [...document.querySelectorAll('strong[class^=verdict-]')].map(e => e.className),
  }));
});
</script>
"""


@pytest.mark.skipif(CHROMIUM is None, reason="no chromium here (Debian: apt install chromium)")
def test_the_paper_report_renders_its_claims_and_fits_the_page(paper_run):
    index = page.write(paper_run, render=False)
    probe = index.with_name("_browser_check.html")  # beside the page: the images resolve
    probe.write_text(index.read_text().replace("</body>", CHECK + "</body>"))
    r = subprocess.run(
        [
            CHROMIUM,
            "--headless",
            "--no-sandbox",
            "--disable-gpu",
            f"--window-size={WIDTH},1000",
            "--virtual-time-budget=20000",
            "--dump-dom",
            probe.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    probe.unlink()
    marker = 'data-check="'
    assert marker in r.stdout, r.stderr[-2000:]
    check = json.loads(html.unescape(r.stdout.split(marker, 1)[1].split('"', 1)[0]))
    assert check["images"] > 5 and check["broken"] == [], check
    assert check["scroll_width"] <= check["inner_width"], check  # nothing runs off the right
    assert check["overflowing"] == [], check
    assert check["tables"] >= 4  # identification, modes, per mode, claims: HTML tables
    from absynth.study.config import experiment_file

    claims = experiment_file.load(experiment_file.seed("healthy")).claims  # the paper's, every kind
    assert len(check["verdicts"]) == len(claims) and "verdict-ok" in check["verdicts"]
