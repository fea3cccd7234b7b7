"""``flockz view`` in a real headless browser (Debian's chromium): the page loads from a file://
URL with the network off, logs no console error, and its slider moves the drones; bad runs are
refused with a clear error."""

from __future__ import annotations

import io
import os
import re
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

import flockz
from flockz.logs.runlog import batch_to_mcap
from harness import cli, needs_processes

pytestmark = [needs_processes, pytest.mark.slow]

CHROMIUM = shutil.which("chromium")
DRIVER = shutil.which("chromedriver")
FIGURE = Path(__file__).resolve().parents[2] / "docs" / "figures" / "view-demo.png"


def _browser():  # type: ignore[no-untyped-def]
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1400,900",
                "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--disable-background-networking"):
        opts.add_argument(arg)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    driver = webdriver.Chrome(service=Service(DRIVER), options=opts)
    driver.execute_cdp_cmd("Network.enable", {})
    driver.execute_cdp_cmd("Network.emulateNetworkConditions",
                           {"offline": True, "latency": 0, "downloadThroughput": 0, "uploadThroughput": 0})
    return driver


def _scene_crop(png: bytes, box: dict[str, float]) -> np.ndarray:
    from PIL import Image

    image = Image.open(io.BytesIO(png)).convert("RGB")
    return np.asarray(image.crop((int(box["x"]), int(box["y"]), int(box["x"] + box["width"]),
                                  int(box["y"] + box["height"]))))


@pytest.mark.skipif(CHROMIUM is None or DRIVER is None, reason="chromium and chromedriver are not installed")
def test_the_page_opens_offline_and_its_slider_moves_the_drones(tmp_path: Path) -> None:
    from selenium.webdriver.common.action_chains import ActionChains

    sc = flockz.Scenario.builtin("demo").replace(agents=10, duration=60.0)
    batch_to_mcap(flockz.simulate(sc, 3, messages=True), tmp_path / "run.mcap")
    proc = cli(["view", str(tmp_path / "run.mcap"), "-o", str(tmp_path / "run.html")], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    html = (tmp_path / "run.html").read_text()
    assert re.search(r"<script[^>]*\ssrc=", html) is None  # no script from elsewhere: it is all inside
    assert "Plotly.newPlot" in html
    driver = _browser()
    try:
        driver.get((tmp_path / "run.html").as_uri())
        deadline = time.monotonic() + 120
        while not driver.execute_script(
                "const g = document.querySelector('.js-plotly-plot'); return !!(g && g._fullLayout);"):
            assert time.monotonic() < deadline, "the plot never rendered"
            time.sleep(0.2)
        time.sleep(1.0)
        box = driver.execute_script(  # the 3D panel: plotly's div of the scene
            "const r = document.getElementById('scene').getBoundingClientRect();"
            "return {x: r.x, y: r.y, width: r.width, height: r.height};")
        before = driver.get_screenshot_as_png()
        rail = driver.find_element("css selector", ".slider-rail-rect")
        # A click on the slider's rail, right of its middle: a later time.
        ActionChains(driver).move_to_element_with_offset(rail, int(rail.rect["width"] * 0.3), 0).click() \
            .perform()
        time.sleep(2.0)
        active = driver.execute_script(
            "return document.querySelector('.js-plotly-plot')._fullLayout.sliders[0].active")
        after = driver.get_screenshot_as_png()
        errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    finally:
        driver.quit()
    assert errors == []
    assert active > 0
    a, b = _scene_crop(before, box), _scene_crop(after, box)
    assert a.shape == b.shape and a.size > 0
    assert (np.abs(a.astype(int) - b.astype(int)).sum(axis=2) > 30).sum() > 50  # the drones moved
    (tmp_path / "view.png").write_bytes(after)
    if os.environ.get("FLOCKZ_UPDATE_FIGURES"):  # how docs/figures/view-demo.png was made
        FIGURE.write_bytes(after)


def test_a_run_that_is_not_a_flockz_run_is_refused_with_its_reason(tmp_path: Path) -> None:
    np.savez(tmp_path / "other.npz", x=np.arange(3))
    proc = cli(["view", str(tmp_path / "other.npz"), "-o", str(tmp_path / "o.html")], cwd=tmp_path)
    assert proc.returncode == 2 and "not a flockz run" in proc.stderr and "Traceback" not in proc.stderr
    # A foreign MCAP file: valid, but nothing of flockz in it.
    from mcap.writer import Writer

    with open(tmp_path / "foreign.mcap", "wb") as f:
        w = Writer(f)
        w.start()
        sid = w.register_schema("other.Thing", "jsonschema", b"{}")
        cid = w.register_channel("/thing", "json", sid)
        w.add_message(cid, log_time=1, data=b"{}", publish_time=1)
        w.finish()
    proc = cli(["view", str(tmp_path / "foreign.mcap")], cwd=tmp_path)
    assert proc.returncode == 2 and "is it a flockz recording?" in proc.stderr
    # A recording cut short before it holds two ticks.
    sc = flockz.Scenario.builtin("demo").replace(agents=4, duration=5.0)
    whole = batch_to_mcap(flockz.simulate(sc, 1, messages=True), tmp_path / "whole.mcap").read_bytes()
    (tmp_path / "cut.mcap").write_bytes(whole[:1500])
    proc = cli(["view", str(tmp_path / "cut.mcap")], cwd=tmp_path)
    assert proc.returncode == 2 and "cut.mcap" in proc.stderr and "Traceback" not in proc.stderr
    assert not (tmp_path / "run.html").exists()
