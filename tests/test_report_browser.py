"""The HTML report in a real headless browser (issue 18): Debian's chromium driven by
selenium through chromedriver, the page opened from disk with the network cut off.

The report is of a real flight: ``tandemarm scenario 3.1 --controller bc,ac --report``. The
test checks that every plot drew every trace it was given, that the 3-D view draws the
vehicle (pixels read back from its WebGL canvas, with the vehicle shown and hidden), that
pressing play moves the time slider, the vehicle and the gripper, that the controller switch
loads the other controller's run, that the console has no error and that nothing was fetched;
it saves screenshots under its temporary folder (printed).

``make test`` installs chromium and chromium-driver when missing (``make browser``); where
they are absent the test is skipped with the reason.
"""

from __future__ import annotations

import io
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tandemarm import status

pytestmark = pytest.mark.slow

CHROMIUM = shutil.which("chromium")
CHROMEDRIVER = shutil.which("chromedriver")
_WHY = ("Debian's chromium and chromium-driver are not installed (`make browser` installs "
        "them with apt-get, which needs root and the Debian archive)")


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> Path:
    if not (CHROMIUM and CHROMEDRIVER):
        pytest.skip(_WHY)
    pytest.importorskip("selenium", reason="selenium is in the test extra: pip install -e .[test]")
    out = tmp_path_factory.mktemp("browser") / "scenario"
    exe = Path(sys.executable).with_name("tandemarm")
    proc = subprocess.run([str(exe), "scenario", "3.1", "--controller", "bc,ac", "--out",
                           str(out), "--report"], capture_output=True, text=True, timeout=900)
    assert proc.returncode in (status.OK, status.LOST), proc.stdout[-2000:] + proc.stderr[-2000:]
    assert f"report: {out / 'report.html'}" in proc.stdout
    return out / "report.html"


@pytest.fixture(scope="module")
def browser(report, tmp_path_factory):
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    opts = Options()
    opts.binary_location = CHROMIUM
    profile = tmp_path_factory.mktemp("chromium-profile")
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--use-angle=swiftshader",
              "--enable-unsafe-swiftshader", "--disable-quic", "--no-first-run",
              "--disable-background-networking", "--disable-component-update", "--disable-sync",
              "--disable-dev-shm-usage", f"--user-data-dir={profile}", "--window-size=1400,1000",
              # no network: every host unresolvable, every request to a closed proxy
              "--host-resolver-rules=MAP * ~NOTFOUND", "--proxy-server=127.0.0.1:9"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    try:
        d = webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)
    except Exception as err:  # a chromium that cannot start here: say why
        pytest.skip(f"chromium did not start: {type(err).__name__}: {str(err)[:300]}")
    d.set_network_conditions(offline=True, latency=0, download_throughput=0,
                             upload_throughput=0)
    d.set_script_timeout(60)
    yield d
    d.quit()


def _png_colors(png: bytes) -> int:
    from PIL import Image  # matplotlib's dependency

    im = Image.open(io.BytesIO(png)).convert("RGB")
    return len(im.getcolors(maxcolors=1 << 20) or [])


_PIXELS = """
const c = window.__replay.canvas;
const cv = document.createElement('canvas'); cv.width = c.width; cv.height = c.height;
const g = cv.getContext('2d'); g.drawImage(c, 0, 0);
const d = g.getImageData(0, 0, cv.width, cv.height).data;
let n = 0;
for (let i = 0; i < d.length; i += 4) {
  if (Math.abs(d[i] - 0xf7) + Math.abs(d[i + 1] - 0xf9) + Math.abs(d[i + 2] - 0xfc) > 24) n++;
}
return [n, d.length / 4];
"""


def test_report_in_a_headless_browser(report, browser, tmp_path):
    t0 = time.monotonic()
    d = browser
    shots = Path(os.environ.get("TANDEMARM_SCREENSHOTS", tmp_path / "screenshots"))
    shots.mkdir(parents=True, exist_ok=True)
    d.get(report.resolve().as_uri())
    st = None
    for _ in range(240):
        st = d.execute_script("return window.__report")
        if st and st["plotsReady"] and st["replayReady"]:
            break
        time.sleep(0.25)
    assert st and st["plotsReady"] and st["replayReady"], st
    assert st["errors"] == [] and st["plotsDone"] == st["plotsTotal"] >= 2
    d.save_screenshot(str(shots / "page_top.png"))

    # every plot: the traces it was given, each drawn with a non-empty path, pixels on screen
    plots = d.execute_script("""
      return Array.from(document.querySelectorAll('div.plot')).map(function (gd) {
        const lines = Array.from(gd.querySelectorAll('g.trace.scatter path.js-line'));
        return {id: gd.id, want: Number(gd.dataset.traces), data: gd.data ? gd.data.length : -1,
                drawn: gd.querySelectorAll('g.trace').length,
                empty: lines.filter(function (p) {
                  return (p.getAttribute('d') || '').length < 4; }).length,
                lines: lines.length};
      });""")
    assert len(plots) == st["plotsTotal"]
    for p in plots:
        assert p["want"] == p["data"] == p["drawn"] > 0, p
        assert p["lines"] > 0 and p["empty"] == 0, p
    for p in plots:
        el = d.find_element("id", p["id"])
        d.execute_script("arguments[0].scrollIntoView()", el)
        png = el.screenshot_as_png
        (shots / f"{p['id']}.png").write_bytes(png)
        assert _png_colors(png) > 50, p["id"]  # lines and text, not a blank box

    # the 3-D view draws, and draws the vehicle
    view = d.find_element("id", "replay")
    d.execute_script("arguments[0].scrollIntoView()", view)
    time.sleep(0.5)
    with_vehicle, total = d.execute_script(_PIXELS)
    d.execute_script("window.__replay.setVehicleVisible(false)")
    time.sleep(0.3)
    without, _ = d.execute_script(_PIXELS)
    d.execute_script("window.__replay.setVehicleVisible(true)")
    assert with_vehicle > 0.02 * total, (with_vehicle, total)
    assert with_vehicle - without > 0.002 * total, (with_vehicle, without, total)
    d.save_screenshot(str(shots / "replay_start.png"))

    # play (speed 2×) moves the slider, the vehicle and the gripper
    from selenium.webdriver.support.ui import Select

    Select(d.find_element("id", "rp-speed")).select_by_visible_text("2")
    s0 = d.execute_script("return window.__replay.state()")
    d.find_element("id", "rp-play").click()
    time.sleep(2.5)
    s1 = d.execute_script("return window.__replay.state()")
    assert s1["slider"] > s0["slider"] and s1["t"] > s0["t"] + 1.0, (s0, s1)
    assert s1["vehicle"] != s0["vehicle"], (s0, s1)
    moved = sum((a - b) ** 2 for a, b in zip(s1["gripper"], s0["gripper"], strict=True)) ** 0.5
    assert moved > 0.01, (s0, s1)
    if d.execute_script("return window.__replay.state().playing"):  # not at the end yet
        d.find_element("id", "rp-play").click()
    paused = d.execute_script("return window.__replay.state()")
    assert not paused["playing"]
    d.save_screenshot(str(shots / "replay_playing.png"))

    # the controller switch loads the other controller's run at the same time
    Select(d.find_element("id", "rp-ctrl")).select_by_visible_text("AC")
    s2 = d.execute_script("return window.__replay.state()")
    assert d.find_element("id", "rp-info").text.startswith("AC")
    assert abs(s2["t"] - paused["t"]) < 0.2, (paused, s2)

    # nothing fetched, nothing wrong in the console
    assert d.execute_script("return performance.getEntriesByType('resource').length") == 0
    logs = d.get_log("browser")
    severe = [e for e in logs if e.get("level") == "SEVERE"]
    assert severe == [], severe
    print(f"screenshots: {shots}; browser part {time.monotonic() - t0:.1f} s")
