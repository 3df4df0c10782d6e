"""report.html in a real browser: headless Chromium (the system's, driven by playwright) renders
it without console errors, loads every figure, shows one row per controller, sorts on a header
click and switches the summary's metric; a screenshot of the page is kept."""

from __future__ import annotations

import json
import shutil
import textwrap

import pytest

pytest.importorskip("pyarrow")
sync_api = pytest.importorskip("playwright.sync_api")

from adaptive_contact.compare import compare  # noqa: E402

BROWSERS = ("chromium", "chromium-browser", "google-chrome")

SUITE = """
    name = "browser"
    description = "two scenarios x three controllers, 0.5 s"
    duration = 0.5
    stride = 5
    [controllers.adaptive]
    type = "adaptive"
    [controllers.hybrid-oracle]
    label = "hybrid <true> & normal"
    type = "hybrid"
    assumed_normal = "true"
    [controllers.frozen]
    type = "frozen"
    [[scenarios]]
    name = "paper"
    scenario = "paper"
    [[scenarios]]
    name = "soft"
    scenario = "paper"
    set = { "contact.stiffness" = 2e3, "estimates.stiffness" = 1.9e3 }
"""


def system_browser() -> str | None:
    return next((p for p in map(shutil.which, BROWSERS) if p), None)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    path = out / "suite.toml"
    path.write_text(textwrap.dedent(SUITE))
    rows, paths = compare(path, out / "o", workers=1)
    return rows, paths["html"]


def test_the_report_renders_in_headless_chromium(report, tmp_path):
    exe = system_browser()
    if exe is None:
        pytest.skip(
            "no Chromium on this machine (looked for chromium, chromium-browser, google-chrome): "
            "install the Debian package 'chromium' to run this test; .ci/run installs it"
        )
    rows, html = report
    errors = []
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=exe, args=["--no-sandbox"])
        try:
            page = browser.new_page(viewport={"width": 1300, "height": 900})
            page.on("console", lambda m: errors.append(m.text) if m.type == "error" else None)
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(html.as_uri())
            page.wait_for_load_state("load")
            images = page.evaluate(
                "[...document.images].map(i => [i.complete, i.naturalWidth, i.naturalHeight])"
            )
            assert len(images) == 4 and all(ok and w > 100 and h > 100 for ok, w, h in images), images
            summary = page.locator("table.summary:visible")
            assert summary.count() == 1
            labels = summary.locator("tbody tr td:first-child").all_inner_texts()
            assert sorted(labels) == ["adaptive", "frozen", "hybrid <true> & normal"]
            data = json.loads(page.locator("#suite-data").text_content())
            assert data["labels"] == ["adaptive", "hybrid <true> & normal", "frozen"]

            def column(table, i):
                return [
                    float(v)
                    for v in table.locator(f"tbody tr td:nth-child({i})").evaluate_all(
                        "cells => cells.map(c => c.dataset.v)"
                    )
                ]

            header = summary.locator("thead th", has_text="paper")
            header.click()
            up = column(summary, 2)
            assert up == sorted(up) and "sorted-asc" in header.get_attribute("class")
            header.click()
            assert column(summary, 2) == sorted(up, reverse=True)
            # the summary shows another metric when one is chosen
            page.select_option("#metric", "max_abs_torque_Nm")
            shown = page.locator("table.summary:visible")
            assert shown.get_attribute("data-metric") == "max_abs_torque_Nm"
            torques = sorted(column(shown, 2))
            expect = sorted(r["max_abs_torque_Nm"] for r in rows if r["scenario"] == "paper")
            assert torques == pytest.approx(expect, rel=1e-9)
            # the best cell of a column is marked, and the detail tables have one row per controller
            assert page.locator("table.summary:visible td.best").count() >= 2
            assert page.locator("table.detail").count() == 2
            assert all(t.locator("tbody tr").count() == 3 for t in page.locator("table.detail").all())
            shot = tmp_path / "report.png"
            page.screenshot(path=str(shot), full_page=True)
            assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 50_000
        finally:
            browser.close()
    assert errors == []
