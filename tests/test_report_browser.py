"""The report renders in headless Chromium and every image in it loads (`make test-browser`)."""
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
    shot = report / "report.png"
    subprocess.run([CHROMIUM, *FLAGS, f"--user-data-dir={tmp_path / 'profile'}", "--window-size=1200,2400",
                    f"--screenshot={shot}", (report / "report.html").as_uri()],
                   capture_output=True, text=True, timeout=120)
    assert shot.exists() and shot.stat().st_size > 20_000  # a rendered page, not a blank one
