"""`godeform eval --report` and `godeform report` in a real browser: headless Chromium
opens the self-contained HTML file with the network off, its script runs without an
error, the 3D views' canvases show drawn points, and the paired differences in the page
are those of scripts/paired_differences.py on the same results."""

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
BINARY = ROOT / "target" / "release" / "godeform"
CHROMIUM = ("chromium-headless-shell", "chromium")


def browser():
    for name in CHROMIUM:
        path = shutil.which(name)
        if path:
            return path
    pytest.fail("no headless Chromium (bash scripts/setup.sh installs chromium-headless-shell)")


def godeform(*args):
    if not BINARY.exists():
        pytest.skip(f"{BINARY} is not built (bash scripts/setup.sh builds it)")
    out = subprocess.run([str(BINARY), *map(str, args)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    return out


def chromium(*args, timeout=120):
    # No network: every fetch the page tried would fail and show as a console error.
    flags = ["--headless", "--no-sandbox", "--disable-gpu", "--proxy-server=127.0.0.1:9", "--proxy-bypass-list=<-loopback>"]
    return subprocess.run([browser(), *flags, *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("report")
    data = tmp / "data"
    godeform("dataset", "generate", data, "--shapes-per-category", "12", "--templates", "2",
             "--resolution", "64", "--views", "1", "--points", "1024", "-q")
    report = tmp / "eval.html"
    godeform("eval", data, "--method", "identity", "--method", "model", "--selection", "random",
             "--category", "chair,mug", "--device", "cpu", "--report", report, "-q")
    return data, report


def test_the_report_draws_its_3d_views_in_chromium_without_errors(evaluated, tmp_path):
    _, report = evaluated
    html = report.read_text()
    # Self-contained: nothing is loaded from elsewhere.
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:)?//""", html)
    assert "<link" not in html and "import(" not in html
    dom = chromium("--virtual-time-budget=5000", "--enable-logging=stderr", "--v=0", "--dump-dom", report.as_uri())
    assert dom.returncode == 0, dom.stderr
    assert 'data-error' not in dom.stdout, dom.stdout[-2000:]
    drawn = re.search(r'data-drawn="(\d+)"', dom.stdout)
    assert drawn, "the viewer script did not finish"
    # Two targets (one per category), each with template, prediction and truth clouds.
    assert int(drawn.group(1)) >= 2 * 3 * 500, drawn.group(1)
    console = [line for line in dom.stderr.splitlines() if "CONSOLE" in line or "Uncaught" in line]
    assert not console, console
    # A screenshot of the first view: the canvas holds coloured points on white.
    shot = tmp_path / "shot.png"
    probe = tmp_path / "probe.html"
    # Only the 3D views, scrolled into the screenshot's window.
    probe.write_text(html.replace("<body>", "<body><style>body > :not(#views):not(script) { display: none; }</style>", 1))
    out = chromium("--virtual-time-budget=5000", "--window-size=1000,800", f"--screenshot={shot}", probe.as_uri())
    assert out.returncode == 0 and shot.exists(), out.stderr
    from PIL import Image

    pixels = np.asarray(Image.open(shot).convert("RGB")).astype(int)
    # Saturated pixels: correspondence colours differ across channels; text and borders
    # are grey.
    coloured = (pixels.max(-1) - pixels.min(-1)) > 60
    assert coloured.sum() > 2000, coloured.sum()


def test_report_command_pairs_like_the_reference_script(evaluated, tmp_path):
    data, _ = evaluated
    out = tmp_path / "again.html"
    godeform("report", data, "--out", out, "-q")
    html = out.read_text()
    rows = re.findall(r"<tr><td>([^<]+)</td><td>(seen|unseen) random</td><td>(\d+)</td><td>([+-][\d.]+) &plusmn; ([\d.]+)</td>", html)
    assert rows, html[:2000]
    results = data / "eval" / "results.jsonl"
    for method, split, pairs, mean, se in rows:
        ref = subprocess.run(
            [sys.executable, str(ROOT / "scripts" / "paired_differences.py"), "identity", str(results), "--selection", "random"],
            capture_output=True, text=True, check=True,
        ).stdout
        line = next(l for l in ref.splitlines() if l.startswith(f"| {method} | {split} |"))
        cells = [c.strip() for c in line.strip("|").split("|")]
        assert cells[2] == pairs
        assert cells[3] == f"{float(mean):+.2f} ± {float(se):.2f}", (cells, mean, se)
    # The grid and views are of the model's predictions (the method with a folder).
    assert "Qualitative results of model@" in html
    assert json.loads(re.search(r'<script id="report-data" type="application/json">(.*?)</script>', html, re.S).group(1))["targets"]


def test_eval_report_and_the_report_command_write_the_same_file(evaluated, tmp_path):
    data, report = evaluated
    out = tmp_path / "same.html"
    godeform("report", data, "--out", out, "-q")
    assert out.read_bytes() == report.read_bytes()
    # The table carries the moved meshes' CD beside the points' (in brackets).
    assert re.search(r"<td>\d+\.\d\d \(\d+\.\d\d\) / ", report.read_text())
