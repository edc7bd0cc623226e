"""The demo page: served, configured and locked down through the ASGI app, then used in headless
Chromium (Debian's chromium + chromium-driver, driven by selenium) against a real server on the
bundled store: upload the example frame, wait for the poses, check the table, take a screenshot."""

from __future__ import annotations

import base64
import hashlib
import json
import os
import re
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

from service.testing.server import serving

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
PAGE = ROOT / "service" / "api" / "static" / "demo.html"


def page_config(html: str) -> dict[str, Any]:
    block = re.search(r'<script type="application/json" id="demo-config">(.*?)</script>', html)
    assert block is not None
    return dict(json.loads(block.group(1)))


async def test_the_page_is_served_with_the_examples_camera(client: httpx.AsyncClient) -> None:
    r = await client.get("/demo")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    camera = json.loads((EXAMPLES / "camera.json").read_text())
    config = page_config(r.text)
    for k in ("fx", "fy", "cx", "cy", "depth_scale"):
        assert config["camera"][k] == camera[k], k
    r = await client.get("/", follow_redirects=False)
    assert r.status_code == 307 and r.headers["location"] == "/demo"


async def test_the_page_loads_nothing_from_elsewhere(client: httpx.AsyncClient) -> None:
    r = await client.get("/demo")
    html = r.text
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", html)
    assert "@import" not in html and "url(" not in html
    csp = r.headers["content-security-policy"]
    assert "default-src 'none'" in csp and "connect-src 'self'" in csp
    # the inline script and style are allowed by hash, nothing else inline runs
    (script,) = re.findall(r"<script>(.*?)</script>", html, flags=re.S)
    digest = base64.b64encode(hashlib.sha256(script.encode()).digest()).decode()
    assert f"script-src 'sha256-{digest}'" in csp
    assert "unsafe-inline" not in csp and "unsafe-eval" not in csp


async def test_the_page_can_be_turned_off(client_for: Any) -> None:
    async with client_for(demo={"enabled": False}) as c:
        assert (await c.get("/demo")).status_code == 404
        assert (await c.get("/", follow_redirects=False)).status_code == 404


async def test_with_api_keys_the_page_is_public_but_its_calls_are_not(client_for: Any) -> None:
    async with client_for(auth={"api_keys": ["k1"]}) as c:
        assert (await c.get("/demo")).status_code == 200
        assert (await c.get("/v1/models")).status_code == 401
        headers = {"Authorization": "Bearer k1"}
        assert (await c.get("/v1/models", headers=headers)).status_code == 200


# --- in a real browser ---------------------------------------------------------------------

CHROMIUM_FLAGS = (
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--window-size=1280,1100",
)


def _chromium() -> tuple[str, str]:
    """Debian's chromium and its driver; the test is skipped (with the reason) only without
    them (.ci/run installs both: `make chromium`)."""
    browser = shutil.which("chromium") or shutil.which("chromium-browser")
    driver = shutil.which("chromedriver")
    if browser is None or driver is None:
        pytest.skip("Chromium is not installed (apt-get install chromium chromium-driver)")
    return browser, driver


@pytest.fixture
def browser(tmp_path: Path) -> Iterator[Any]:
    binary, driver_path = _chromium()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = binary
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={tmp_path / 'chromium-profile'}")
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    os.environ.setdefault("SE_OFFLINE", "true")  # never let selenium look for a driver online
    driver = webdriver.Chrome(service=Service(executable_path=driver_path), options=options)
    driver.set_page_load_timeout(30)
    try:
        yield driver
    finally:
        driver.quit()


@pytest.mark.live
@pytest.mark.slow
def test_the_demo_in_headless_chromium(browser: Any, tmp_path: Path) -> None:
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support import expected_conditions as ec
    from selenium.webdriver.support.ui import Select, WebDriverWait

    store = ROOT / "model_store"
    with serving(store, SEXTANT_BATCHING__WARMUP="false") as url:
        expected = httpx.post(
            url + "/v1/pose",
            files={"rgb": ("scene.jpg", (EXAMPLES / "scene.jpg").read_bytes(), "image/jpeg")},
            data={"camera": (EXAMPLES / "camera.json").read_text()},
            timeout=30,
        ).json()
        wait = WebDriverWait(browser, 30)
        browser.get(url + "/demo")
        wait.until(lambda d: d.find_element(By.ID, "pipeline").find_elements(By.TAG_NAME, "option"))
        assert Select(browser.find_element(By.ID, "pipeline")).first_selected_option.get_attribute(
            "value"
        ) == ("lmo-rgb")
        assert float(browser.find_element(By.ID, "fx").get_attribute("value")) == 572.4114
        browser.find_element(By.ID, "rgb").send_keys(str(EXAMPLES / "scene.jpg"))
        browser.find_element(By.ID, "run").click()
        wait.until(
            ec.text_to_be_present_in_element_attribute((By.ID, "status"), "data-state", "done")
        )
        status = browser.find_element(By.ID, "status").text
        rows = browser.find_elements(By.CSS_SELECTOR, "#poses tr")
        table = [[td.text for td in r.find_elements(By.TAG_NAME, "td")] for r in rows]
        segments = browser.find_elements(By.CSS_SELECTOR, "#timing-bar div")
        canvas = browser.find_element(By.ID, "frame")
        size = (canvas.get_attribute("width"), canvas.get_attribute("height"))
        shot = tmp_path / "demo.png"
        assert browser.save_screenshot(str(shot))
        console = [e for e in browser.get_log("browser") if e["level"] in ("SEVERE", "WARNING")]

    print(f"screenshot: {shot}")
    assert shot.stat().st_size > 10_000
    assert f"{len(expected['poses'])} pose(s) from lmo-rgb" in status
    assert len(table) == len(expected["poses"]) >= 3
    for cells, pose in zip(table, expected["poses"], strict=True):
        assert cells[0].endswith(f"{pose['object_name']} ({pose['object_id']})")
        assert float(cells[2]) == pytest.approx(pose["confidence"], abs=1e-3)
        assert [float(v) for v in cells[3:6]] == pytest.approx(pose["translation_m"], abs=1e-4)
        assert len(cells) == 9  # object, solver, confidence, x y z, roll pitch yaw
    assert {s.get_attribute("data-stage") for s in segments} >= {"detect", "pose"}
    assert size == ("640", "480")  # the frame itself, cuboids drawn on it
    assert console == [], console  # no CSP violation, no script error
