"""The headless-browser helper itself (tests/browser.py): DOM queries, requests, errors and
a pixel check that tells a drawn page from a blank one."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.browser import Browser, BrowserError, distinct_pixel_fraction, require_chromium

PAGE = """<!doctype html><html><body style="margin:0;background:#fff">
<p id="greeting">hello</p>
<img id="local" src="dot.png" width="4" height="4">
<canvas id="drawn" width="200" height="100"></canvas>
<div id="blank" style="width:200px;height:100px"></div>
<script>
  const c = document.getElementById('drawn').getContext('2d');
  c.fillStyle = '#1f77b4'; c.fillRect(20, 20, 160, 60);
  console.error('a console error');
</script></body></html>
"""


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with Browser(require_chromium()) as b:
        yield b


def test_page_dom_requests_errors_and_pixels(browser: Browser, tmp_path: Path) -> None:
    import matplotlib.image

    matplotlib.image.imsave(tmp_path / "dot.png", [[0.0, 1.0], [1.0, 0.0]])
    (tmp_path / "page.html").write_text(PAGE)
    page = browser.new_page(width=640, height=480)
    page.goto((tmp_path / "page.html").as_uri())

    assert page.evaluate("document.getElementById('greeting').textContent") == "hello"
    assert page.evaluate("document.getElementById('local').naturalWidth") == 2
    assert page.requests == [(tmp_path / "page.html").as_uri(), (tmp_path / "dot.png").as_uri()]
    assert any("a console error" in e for e in page.errors)

    drawn = page.screenshot(clip=page.bounding_box("#drawn"))
    blank = page.screenshot(clip=page.bounding_box("#blank"))
    # the rectangle covers 160 x 60 of the 200 x 100 canvas
    assert distinct_pixel_fraction(drawn) == pytest.approx(0.48, abs=0.02)
    assert distinct_pixel_fraction(blank) == 0.0

    with pytest.raises(BrowserError, match="no element"):
        page.bounding_box("#missing")
    with pytest.raises(BrowserError, match="ReferenceError"):
        page.evaluate("no_such_variable")
