"""The admin page's study report in a real Chromium: not made yet, regenerate, then the report in its frame."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from app.analysis.simulate import SimulationConfig, run_study
from app.settings import Settings
from tests.quiet import without_devices
from tests.web.conftest import OffOrigin, serve, shot, sign_in


@pytest.fixture(scope="module")
def station(tmp_path_factory) -> Iterator[object]:
    settings = Settings(data_dir=tmp_path_factory.mktemp("report-page") / "data", viser_port=0,
                        **without_devices(), _env_file=None)
    for live in serve(settings):
        run_study(settings.db_url, config=SimulationConfig(subjects=3, seed=11, mode="generated"))
        yield live


def test_the_admin_regenerates_and_reads_the_study_report(browser, station) -> None:
    context = browser.new_context(viewport={"width": 1280, "height": 900})
    page = context.new_page()
    off = OffOrigin(station)
    page.on("request", off)
    sign_in(page, station, "ada", "/admin")
    status = page.get_by_test_id("report-status")
    page.wait_for_function("document.querySelector('[data-testid=report-status]').textContent.includes('Not made yet')")
    assert page.get_by_test_id("report-frame").is_hidden()
    page.get_by_test_id("report-regenerate").click()
    page.wait_for_function(
        "document.querySelector('[data-testid=report-status]').textContent.includes('Made ')", timeout=900_000)  # a hung job only
    assert "3 subjects" in status.inner_text() and "by ada" in status.inner_text()
    frame = page.frame_locator("[data-testid=report-frame]")
    frame.locator("h1").wait_for(timeout=120_000)
    assert frame.locator("h1").inner_text() == "Study report"
    assert frame.locator("img").count() >= 4
    assert page.get_by_test_id("report-numbers").get_attribute("href").startswith("/api/analysis/numbers.csv")
    shot(page, "admin-study-report")
    assert off.outside == []
    context.close()
