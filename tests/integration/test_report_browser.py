"""The report in a real headless browser (Debian's chromium, installed by .ci/run): it loads without console
errors, every image decodes, no table is wider than a 1100 px window; a screenshot is written beside it."""
from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from helpers.report_cases import make_outputs, make_run
from skinav_graph.evaluate import evaluate_solutions
from skinav_graph.report import figures as F
from skinav_graph.report import single

CHROMIUM = Path("/usr/bin/chromium")
# as root in a closed network: no sandbox, no GPU, no background connections (they are refused here); launch()
# starts every browser with a fresh temporary profile (user data dir)
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync"]

pytestmark = [pytest.mark.browser,
              pytest.mark.skipif(not CHROMIUM.exists() or shutil.which("chromium") is None,
                                 reason="Debian's chromium is not installed (.ci/run installs it: apt-get install chromium)")]


def test_report_loads_renders_and_fits_1100_px(tmp_path):
    sync_playwright = pytest.importorskip("playwright.sync_api", reason="playwright is not installed").sync_playwright
    run = make_run(static_s=15.0, motion_s=30.0, end_s=3.0)
    outputs = make_outputs(run, solvers=("ekf_rts", "graph_batch", "graph_isam2"))    # wide split table
    evs = evaluate_solutions(run, F.all_solutions(outputs), estimate_boresight=False)
    single.write_report(tmp_path, run, outputs, {n: e.metrics for n, e in evs.items()}, evaluations=evs)
    page_file = tmp_path / "report.html"
    errors = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=str(CHROMIUM), args=FLAGS,
                                    env={"HOME": str(tmp_path)})
        try:
            page = browser.new_page(viewport={"width": 1100, "height": 900})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(page_file.as_uri(), wait_until="load")
            images = page.evaluate("Array.from(document.images).map(i => [i.alt, i.complete, i.naturalWidth])")
            tables = page.evaluate("Array.from(document.querySelectorAll('table')).map(t => "
                                   "[t.rows[0].cells[0].textContent, t.getBoundingClientRect().right])")
            width = page.evaluate("document.documentElement.clientWidth")
            scroll = page.evaluate("document.documentElement.scrollWidth")
            page.screenshot(path=str(tmp_path / "report.png"))
        finally:
            browser.close()
    assert errors == []
    assert len(images) == len(list((tmp_path / single.FIGURE_DIR).iterdir())) >= 8
    assert all(complete and w > 0 for _, complete, w in images), images
    assert len(tables) >= 8
    assert all(right <= width for _, right in tables), [t for t in tables if t[1] > width]
    assert scroll <= width                                    # nothing sticks out sideways
    shot = (tmp_path / "report.png").read_bytes()
    assert shot[:8] == b"\x89PNG\r\n\x1a\n" and len(shot) > 50_000
