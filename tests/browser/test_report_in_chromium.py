"""The report as a reader opens it: from disk, offline; every page, picture and link works.

``make test-browser`` builds the report first (``make report``, which runs ``make reproduce`` when
its outputs are missing or stale).
"""
from __future__ import annotations

from pathlib import Path
from urllib.parse import unquote, urlparse

import pytest

from stewart.reproduction import report

PAGES = sorted(report.OUT.glob("*.html")) if report.OUT.exists() else []


def test_the_report_has_a_page_per_notebook_and_an_index():
    names = {p.stem for p in PAGES}
    assert "index" in names
    assert {s.stem for s in report.notebook_sources()} <= names


@pytest.mark.parametrize("page", PAGES, ids=[p.stem for p in PAGES])
def test_a_page_loads_from_disk_with_its_pictures_and_links(page, driver, screenshots):
    from selenium.webdriver.common.by import By

    driver.get_log("browser")  # drop what earlier pages logged
    driver.get(page.as_uri())
    pictures = driver.execute_script(
        "return Array.from(document.images).map(i => [i.currentSrc.slice(0, 80), i.complete, i.naturalWidth])")
    broken = [p for p in pictures if not (p[1] and p[2] > 0)]
    links = [a.get_attribute("href") for a in driver.find_elements(By.CSS_SELECTOR, "a[href]")]
    dead = []
    for href in links:
        u = urlparse(href)
        if u.scheme == "file" and not Path(unquote(u.path)).exists():
            dead.append(href)
        elif u.scheme not in ("file", ""):
            dead.append(f"not local: {href}")
    remote = driver.execute_script(
        "return performance.getEntriesByType('resource').map(r => r.name).filter(n => !n.startsWith('file:') && !n.startsWith('data:'))")
    errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    driver.save_screenshot(str(screenshots / f"report-{page.stem}.png"))
    print(f"{page.name}: {len(pictures)} pictures, {len(links)} links, {page.stat().st_size / 1e3:.0f} kB")
    assert pictures, "a page of the report without a single picture"
    assert not broken, broken
    assert not dead, dead
    assert not remote, remote
    assert not errors, errors
