"""The leaderboard page in headless Chromium: the table and the figures render, and
clicking a header sorts the rows (the bound's row staying first, flagged rows last).

Needs a Chromium binary (Debian's ``chromium``; ``.ci/run`` installs it) and playwright.
Without a binary the test skips, saying so, unless ``SPOOFBENCH_REQUIRE_CHROMIUM=1`` (set
by CI), which turns the skip into a failure.
"""

from __future__ import annotations

import io
import os
import shutil
from pathlib import Path

import leaderboard_plugin  # noqa: F401  (registers toy-bound, flaky, cheat)
import pytest
from leaderboard_data import make_sweep

from spoofbench.leaderboard.board import refresh

#: Where Debian's package puts it, then what PATH offers.
CANDIDATES = ("/usr/bin/chromium", "chromium", "chromium-browser", "google-chrome")


def chromium() -> str | None:
    for name in CANDIDATES:
        found = shutil.which(name)
        if found:
            return found
    return None


def _require_or_skip(why: str) -> None:
    if os.environ.get("SPOOFBENCH_REQUIRE_CHROMIUM", "") not in ("", "0"):
        pytest.fail(f"{why}, and SPOOFBENCH_REQUIRE_CHROMIUM is set (CI must run this test)")
    pytest.skip(why)


@pytest.fixture(scope="module")
def browser():
    binary = chromium()
    if binary is None:
        _require_or_skip("no Chromium binary found (apt-get install chromium)")
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _require_or_skip("playwright is not installed (pip install -e '.[test]')")
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=binary, args=["--no-sandbox"])
        yield browser
        browser.close()


@pytest.fixture(scope="module")
def page_path(tmp_path_factory) -> Path:
    results = tmp_path_factory.mktemp("results")
    sweep = make_sweep(results, figures=True, drop=("residual",))
    return refresh(sweep, results).page


def names(page, body: str) -> list[str]:
    return page.eval_on_selector_all(
        f"#board tbody.{body} tr", "rows => rows.map(r => r.dataset.name)"
    )


def test_table_and_figures_render_and_headers_sort(browser, page_path: Path, tmp_path: Path):
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    page.goto(page_path.as_uri())
    assert names(page, "bound") == ["toy-bound"]
    assert names(page, "ranked") == ["cusum", "quality", "null"]
    assert names(page, "flagged") == ["cheat", "flaky"]
    images = page.eval_on_selector_all(
        "#figures img", "imgs => imgs.map(i => [i.getAttribute('src'), i.complete, i.naturalWidth])"
    )
    assert len(images) == 6  # 2 families x delay, detection, offset
    assert all(complete and width > 0 for _, complete, width in images), images
    shot = page.screenshot(full_page=True)
    from matplotlib.image import imread

    pixels = imread(io.BytesIO(shot), format="png")[..., :3]
    assert pixels.std() > 0.05, "the screenshot is blank"
    table = page.locator("#board").screenshot()
    assert imread(io.BytesIO(table), format="png")[..., :3].std() > 0.05

    # Sort by the ramp MDR (ascending, then descending): quality's 1 m/s, cusum's 0.2,
    # null's none (beyond the grid) last; the bound's row stays where it is.
    header = page.locator("#board thead th", has_text="ramp MDR")
    header.click()
    assert names(page, "ranked") == ["cusum", "quality", "null"]
    header.click()
    assert names(page, "ranked") == ["null", "quality", "cusum"]
    assert names(page, "bound") == ["toy-bound"]
    # By step latency, ascending: whatever the machine, the values shown come in order.
    page.locator("#board thead th", has_text="step µs").click()
    column = page.evaluate(
        """() => {
          const heads = Array.from(document.querySelectorAll("#board thead th"));
          const i = heads.findIndex(h => h.textContent.startsWith("step µs"));
          return Array.from(document.querySelectorAll("#board tbody.ranked tr"))
            .map(r => Number(r.cells[i].dataset.value));
        }"""
    )
    assert column == sorted(column) and len(column) == 3 and all(v > 0 for v in column)
    # Flagged rows sort among themselves and stay below the honest ones.
    page.locator("#board thead th", has_text="detector").click()
    assert names(page, "flagged") == ["cheat", "flaky"]
    rows = page.eval_on_selector_all("#board tbody tr", "rows => rows.map(r => r.dataset.name)")
    assert rows == ["toy-bound", "cusum", "null", "quality", "cheat", "flaky"]
    page.close()


def test_a_missing_chromium_skips_unless_ci_requires_it(monkeypatch):
    monkeypatch.delenv("SPOOFBENCH_REQUIRE_CHROMIUM", raising=False)
    with pytest.raises(pytest.skip.Exception, match="no Chromium binary"):
        _require_or_skip("no Chromium binary found")
    monkeypatch.setenv("SPOOFBENCH_REQUIRE_CHROMIUM", "1")
    with pytest.raises(pytest.fail.Exception, match="CI must run this test"):
        _require_or_skip("no Chromium binary found")
