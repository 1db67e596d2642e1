#!/usr/bin/env python3
"""Drives facetd's web page in headless Chromium (Debian chromium,
chromium-driver, python3-selenium).

  page_test.py URL SHOTS_DIR SAMPLE [TOKEN_URL TOKEN]

URL is a replay facetd without a token; the test loads the page, sees the
live image change when a light is switched on, turns on the saturation
overlay, starts a measurement, watches the progress bar move and the live
view pause, and sees the result and a new history row. With TOKEN_URL it
also loads a token-protected facetd's page, answers the token prompt and
sees the state. One "ok"/"FAIL" line per check; screenshots in SHOTS_DIR.
Exit 0 when every check passed.
"""
import os
import sys
import time

from selenium import webdriver
from selenium.webdriver.chrome.service import Service
from selenium.webdriver.common.by import By

fails = 0


def check(what, cond):
    global fails
    print(("ok   " if cond else "FAIL ") + what, flush=True)
    if not cond:
        fails += 1
    return cond


def wait_for(fn, timeout=20.0, step=0.05):
    t0 = time.time()
    while time.time() - t0 < timeout:
        try:
            v = fn()
            if v:
                return v
        except Exception:
            pass
        time.sleep(step)
    return None


def browser():
    opts = webdriver.ChromeOptions()
    opts.binary_location = "/usr/bin/chromium"
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
              "--window-size=1280,1400", "--user-data-dir=" + os.environ.get("CHROME_PROFILE", "/tmp/facet-chrome")):
        opts.add_argument(a)
    return webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=opts)


# Mean grey of the live <img> (a same-origin blob, so the canvas is readable).
MEAN_JS = """
const img = document.getElementById('live');
if (!img.complete || !img.naturalWidth) return null;
const c = document.createElement('canvas');
c.width = img.naturalWidth; c.height = img.naturalHeight;
const g = c.getContext('2d'); g.drawImage(img, 0, 0);
const d = g.getImageData(0, 0, c.width, c.height).data;
let s = 0, red = 0;
for (let i = 0; i < d.length; i += 4) { s += d[i + 1]; if (d[i] > 200 && d[i + 1] < 60) red++; }
return [s / (d.length / 4), red, parseInt(img.dataset.frame || '0'), c.width, c.height];
"""


def main_page(d, url, shots, sample):
    d.get(url)
    frame = wait_for(lambda: d.execute_script(MEAN_JS))
    check("page loads and shows a live frame (%s)" % (frame,), frame is not None)
    check("live frame is 640x480", frame is not None and frame[3:] == [640, 480])
    leds = d.find_elements(By.CSS_SELECTOR, "#leds button")
    check("LED buttons from the lights list (%d)" % len(leds), len(leds) >= 2)
    d.find_element(By.ID, "led-off").click()
    time.sleep(0.5)
    dark = wait_for(lambda: d.execute_script(MEAN_JS))
    d.find_element(By.ID, "led-L1").click()
    lit = wait_for(lambda: (lambda m: m if m and m[0] > dark[0] + 1 else None)(d.execute_script(MEAN_JS)),
                   timeout=10)
    check("live image changes when L1 goes on (mean grey %.2f -> %s)" % (dark[0], lit and "%.2f" % lit[0]),
          lit is not None)
    f1 = wait_for(lambda: d.execute_script(MEAN_JS))[2]
    time.sleep(1.0)
    f2 = wait_for(lambda: d.execute_script(MEAN_JS))[2]
    check("live frames keep coming (frame %d -> %d in 1 s)" % (f1, f2), f2 - f1 >= 5)
    check("LED button L1 marked on",
          "on" in d.find_element(By.ID, "led-L1").get_attribute("class"))
    wait_for(lambda: d.find_element(By.ID, "focus").text != "–", timeout=5)
    check("focus measure shown (%s)" % d.find_element(By.ID, "focus").text,
          d.find_element(By.ID, "focus").text not in ("", "–"))
    d.save_screenshot(os.path.join(shots, "1-live-L1.png"))

    d.find_element(By.ID, "overlay").click()
    red = wait_for(lambda: (lambda m: m if m and m[1] > 0 else None)(d.execute_script(MEAN_JS)), timeout=10)
    check("saturation overlay paints saturated pixels red (%s px)" % (red and red[1]), red is not None)
    d.save_screenshot(os.path.join(shots, "2-live-overlay.png"))

    rows_before = len(d.find_elements(By.CSS_SELECTOR, "#history tbody tr"))
    d.find_element(By.ID, "sample").send_keys(sample)
    d.find_element(By.ID, "measure").click()
    seen, paused, shot = set(), False, False
    t0 = time.time()
    while time.time() - t0 < 120:
        v = float(d.find_element(By.ID, "progress").get_attribute("value") or 0)
        seen.add(round(v, 3))
        if not d.find_element(By.ID, "live-paused").get_attribute("hidden"):
            paused = True
            if not shot and 0 < v < 1:
                d.save_screenshot(os.path.join(shots, "3-measuring.png"))
                shot = True
        if d.find_element(By.ID, "result-map").get_attribute("data-id"):
            break
        time.sleep(0.05)
    moving = sorted(x for x in seen if 0 < x < 1)
    check("progress bar moves (%d values between 0 and 1: %s)" % (len(moving), moving[:6]), len(moving) >= 2)
    check("live view labelled paused during the measurement", paused)
    rid = wait_for(lambda: d.find_element(By.ID, "result-map").get_attribute("data-id"), timeout=60)
    check("latest result shown (measurement %s)" % rid, bool(rid) and rid.isdigit())
    loaded = wait_for(lambda: d.execute_script(
        "const i=document.getElementById('result-map'); return i.complete && i.naturalWidth > 0"), timeout=10)
    check("sigma map image loaded", bool(loaded))
    stats = d.find_element(By.ID, "result-stats").text
    check("statistics shown (%s)" % stats.replace("\n", "; ")[:120], "σ median" in stats and sample in stats)
    first = wait_for(lambda: (lambda r: r if r and r[0].get_attribute("data-id") == rid else None)(
        d.find_elements(By.CSS_SELECTOR, "#history tbody tr")), timeout=10)
    rows_after = len(d.find_elements(By.CSS_SELECTOR, "#history tbody tr"))
    check("new history row on top (%d -> %d rows)" % (rows_before, rows_after),
          first is not None and rows_after == rows_before + 1)
    pts = d.find_element(By.ID, "trend").get_attribute("data-points")
    check("trend plot drawn for the sample (%s points)" % pts, pts is not None and int(pts) >= 1)
    live = wait_for(lambda: d.find_element(By.ID, "live").get_attribute("data-state") == "live", timeout=10)
    check("live view back after the measurement", bool(live))
    d.save_screenshot(os.path.join(shots, "4-result-history.png"))


def token_page(d, url, tok, shots):
    d.get(url)
    dlg = wait_for(lambda: d.execute_script("return document.getElementById('token-dialog').open"), timeout=10)
    if not check("token prompt on 401", bool(dlg)):
        print("  url %s page %r logs %s" % (d.current_url, d.page_source[:300],
                                             [e["message"][:150] for e in d.get_log("browser")]))
    d.save_screenshot(os.path.join(shots, "5-token-prompt.png"))
    d.find_element(By.ID, "token-input").send_keys(tok)
    d.find_element(By.ID, "token-ok").click()
    st = wait_for(lambda: (lambda t: t if t == "idle" else None)(d.find_element(By.ID, "state").text), timeout=15)
    check("with the token the page shows the state (%s)" % st, st == "idle")
    frame = wait_for(lambda: d.execute_script(MEAN_JS), timeout=10)
    check("and the live view", frame is not None)


def main():
    url, shots, sample = sys.argv[1], sys.argv[2], sys.argv[3]
    os.makedirs(shots, exist_ok=True)
    d = browser()
    try:
        main_page(d, url, shots, sample)
        if len(sys.argv) > 5:
            token_page(d, sys.argv[4], sys.argv[5], shots)
        logs = [e for e in d.get_log("browser") if e.get("level") == "SEVERE"
                and "401" not in e.get("message", "")]
        check("no JavaScript errors (%s)" % [e["message"][:100] for e in logs][:3], not logs)
    finally:
        d.quit()
    return 1 if fails else 0


if __name__ == "__main__":
    sys.exit(main())
