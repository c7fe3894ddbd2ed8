"""The HTML report: one self-contained file (structure in make test, a browser in slow)."""

from __future__ import annotations

import base64
import shutil
import subprocess
from html.parser import HTMLParser
from pathlib import Path

import pytest

from satmpc_bench.interface import api

FIXTURE = Path(__file__).resolve().parent / "data" / "fixture-run"
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


class _Page(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.tags: dict[str, int] = {}
        self.images: list[str] = []
        self.links: list[str] = []

    def handle_starttag(self, tag: str, attrs: list[tuple[str, str | None]]) -> None:
        self.tags[tag] = self.tags.get(tag, 0) + 1
        a = dict(attrs)
        if tag == "img":
            self.images.append(a.get("src") or "")
        for key in ("href", "src"):
            if a.get(key) and tag != "img":
                self.links.append(a[key] or "")


def _parse(text: str) -> _Page:
    page = _Page()
    page.feed(text)
    return page


def test_run_page_is_self_contained_with_tables_and_figures() -> None:
    text = api.report(FIXTURE, "html")
    page = _parse(text)
    assert text.startswith("<!DOCTYPE html>")
    assert page.tags.get("table", 0) >= 6  # Table 1-5, the overall table, statuses
    assert page.tags.get("script", 0) == 0 and page.tags.get("link", 0) == 0 and not page.links
    assert len(page.images) == 3
    for src in page.images:
        assert src.startswith("data:image/png;base64,")
        assert base64.b64decode(src.split(",", 1)[1]).startswith(PNG_MAGIC)
    assert "paper %" in text and "Manifest facts" in text and "http" not in text.split("<body>")[1]
    # It opens with what was run, before the first table.
    body = text.split("<body>")[1]
    assert body.index("<h2>Run</h2>") < body.index("<h2>Table 1")
    summary = body.split("<h2>Run</h2>")[1].split("</table>")[0]
    for row in ("system", "horizon", "samples", "terminal set", "disturbance", "controllers"):
        assert f"<td>{row}</td>" in summary


def _chromium() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.fail(
            "chromium is not installed: make test-slow installs it (apt-get install chromium)"
        )
    return path


@pytest.mark.slow
def test_page_renders_in_a_real_browser_and_its_figures_load(tmp_path: Path) -> None:
    page = tmp_path / "report.html"
    # The test's own probe (not part of the report): count images that decoded.
    probe = (
        "<script>window.onload = () => { const ok = [...document.images].filter("
        "i => i.complete && i.naturalWidth > 0).length; document.body.insertAdjacentHTML("
        "'beforeend', `<p id=probe>${ok} of ${document.images.length}</p>`); };</script>"
    )
    page.write_text(api.report(FIXTURE, "html").replace("</body>", probe + "</body>"))
    out = subprocess.run(
        [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--virtual-time-budget=5000",
         "--dump-dom", page.as_uri()],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-2000:]
    assert '<p id="probe">3 of 3</p>' in out.stdout
    shot = tmp_path / "shot.png"
    subprocess.run(
        [_chromium(), "--headless", "--no-sandbox", "--disable-gpu", f"--screenshot={shot}",
         "--window-size=1200,2400", page.as_uri()],
        capture_output=True, timeout=120, check=True,
    )  # fmt: skip
    assert shot.read_bytes().startswith(PNG_MAGIC) and shot.stat().st_size > 20_000
