"""The report renders in headless Chromium and every image in it loads (`make test-browser`)."""
import json
import re
import shutil
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.browser, pytest.mark.slow]   # runs the whole pipeline

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--allow-file-access-from-files", "--virtual-time-budget=8000"]


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    if CHROMIUM is None:
        pytest.skip("no Chromium found (install Debian's 'chromium' package to run the browser test)")
    out = tmp_path_factory.mktemp("paper")
    proc = subprocess.run([sys.executable, "-m", "nanoscan", "reproduce", "--fast", "--out", str(out)],
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return out


def test_every_image_loads_in_chromium(report, tmp_path):
    html = (report / "report.html").read_text()
    n_img = len(re.findall(r"<img ", html))
    assert n_img >= 8
    # A copy of the page with a probe that writes each image's load state into the DOM.
    probe = ("<script>window.addEventListener('load',function(){var r=[];"
             "document.querySelectorAll('img').forEach(function(i){r.push((i.complete&&i.naturalWidth>0?'OK ':'BAD ')+i.getAttribute('src'))});"
             "var p=document.createElement('pre');p.id='probe';p.textContent=r.join('\\n');document.body.appendChild(p);});</script>")
    page = report / "probe.html"
    page.write_text(html.replace("</body>", probe + "</body>"))
    proc = subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom", page.as_uri()],
                          capture_output=True, text=True, timeout=120)
    m = re.search(r"<pre id=\"probe\">(.*?)</pre>", proc.stdout, re.S)
    assert m, f"probe did not run; chromium said: {proc.stderr[-2000:]}"
    states = m.group(1).strip().splitlines()
    assert len(states) == n_img
    bad = [s for s in states if not s.startswith("OK ")]
    assert not bad, bad


def test_screenshot_renders(report, tmp_path):
    import matplotlib.image as mpimg
    import numpy as np

    shot = report / "report.png"
    subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1200,2400",
                    f"--screenshot={shot}", (report / "report.html").as_uri()],
                   capture_output=True, text=True, timeout=120)
    img = mpimg.imread(shot)[..., :3]
    assert img.shape[:2] == (2400, 1200)                      # the window asked for
    ink = np.mean(np.any(img < 0.9, axis=-1))                 # share of pixels that are not (near) white
    assert ink > 0.03, f"the page rendered almost blank ({100 * ink:.1f} % ink)"
    rows_with_ink = np.mean(np.any(np.any(img < 0.9, axis=-1), axis=1))
    assert rows_with_ink > 0.3, rows_with_ink                 # text and figures down the page, not one banner


def test_rendered_table1_shows_the_figures_of_metrics_json(report, tmp_path):
    # The DOM Chromium built (scripts run, entities resolved) holds Table 1 as metrics.json has it.
    m = json.loads((report / "metrics.json").read_text())
    proc = subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}", "--dump-dom",
                           (report / "report.html").as_uri()], capture_output=True, text=True, timeout=120)
    text = re.sub(r"<[^>]+>", " ", proc.stdout)
    assert "Table 1" in text, proc.stderr[-2000:]
    for loop in ("open_loop", "closed_loop"):
        for rate, ours in m["table1"][f"{loop}_nm"].items():
            paper = m["table1"]["paper"][f"{loop}_nm"][rate]
            cell = f"{ours:.1f} (paper {paper:.1f}, {100 * (ours / paper - 1):+.0f} %)"
            assert cell in text, f"{loop} {rate} Hz: {cell!r} not in the rendered page"
