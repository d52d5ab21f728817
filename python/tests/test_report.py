"""The page `repro report` writes, in a real headless browser: Debian's
Chromium driven through its ChromeDriver by Selenium. The page loads with no
console message of level error (a blocked request or inline script would be
one, under the page's Content-Security-Policy), every figure decodes and is
drawn, the claims table is there, and a screenshot of it is not blank."""

import io
import os
import subprocess
from pathlib import Path

import pytest

from conftest import ROOT

CHROMIUM = Path("/usr/bin/chromium")
DRIVER = Path("/usr/bin/chromedriver")


@pytest.fixture(scope="module")
def page(repro, tmp_path_factory) -> Path:
    """The page of a Fig. 5 run at smoke scale (claims, tables and a figure)."""
    d = tmp_path_factory.mktemp("report")
    run = d / "fig5"
    subprocess.run([str(repro), "run", str(ROOT / "specs" / "fig5.ron"), "--scale", "smoke", "--out", str(run),
                    "--threads", "2", "-q"], check=True, stdout=subprocess.DEVNULL)
    out = d / "fig5.html"
    subprocess.run([str(repro), "report", str(run), "-o", str(out)], check=True, stdout=subprocess.DEVNULL)
    return out


@pytest.fixture(scope="module")
def browser():
    """A headless Chromium that keeps the page's console messages."""
    if not (CHROMIUM.exists() and DRIVER.exists()):
        # scripts/test installs both and sets AGMR_BROWSER_REQUIRED, so CI never skips.
        if os.environ.get("AGMR_BROWSER_REQUIRED") == "1":
            pytest.fail(f"{CHROMIUM} or {DRIVER} missing (Debian's chromium and chromium-driver)")
        pytest.skip("no Chromium here: apt-get install chromium chromium-driver")
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    for a in ["--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--window-size=1280,1600"]:
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(executable_path=str(DRIVER)), options=opts)
    yield driver
    driver.quit()


@pytest.fixture(scope="module")
def loaded(browser, page):
    browser.get(page.as_uri())
    return browser


def test_the_page_loads_with_no_console_error(loaded):
    logs = loaded.get_log("browser")
    errors = [m for m in logs if m["level"] in ("SEVERE", "ERROR")]
    assert errors == [], errors
    assert loaded.title.startswith("Fig. 5: reward drop")


def test_every_figure_decodes_and_is_drawn(loaded):
    from selenium.webdriver.common.by import By

    imgs = loaded.find_elements(By.TAG_NAME, "img")
    assert len(imgs) == 1, "Fig. 5 has one figure"
    for img in imgs:
        w, h = loaded.execute_script("return [arguments[0].complete && arguments[0].naturalWidth, arguments[0].naturalHeight]", img)
        assert w > 100 and h > 100, (img.get_attribute("alt"), w, h)
        assert img.size["width"] > 100 and img.size["height"] > 100, img.size


def test_the_claims_table_is_there(loaded):
    from selenium.webdriver.common.by import By

    rows = loaded.find_element(By.ID, "claims-table").find_elements(By.TAG_NAME, "tr")
    assert len(rows) == 5, "a header, Fig. 5's two claims and the defence against each of its two controls"
    verdicts = [r.find_elements(By.TAG_NAME, "td")[2].text for r in rows[1:]]
    assert all(v in ("true", "false", "inconclusive") for v in verdicts), verdicts
    assert loaded.find_element(By.ID, "audit-verdict").text.startswith("passed: 148 stages")


def test_a_screenshot_is_not_blank(loaded):
    from PIL import Image

    from selenium.webdriver.common.by import By

    loaded.execute_script("arguments[0].scrollIntoView()", loaded.find_element(By.TAG_NAME, "img"))
    shot = Image.open(io.BytesIO(loaded.get_screenshot_as_png())).convert("RGB")
    colours = shot.getcolors(maxcolors=1 << 20)
    assert colours is not None and len(colours) > 50, "a figure has many colours"
    white = max(colours)[0] / (shot.width * shot.height)
    assert white < 0.97, f"{white:.3f} of the screenshot is its most common colour"
