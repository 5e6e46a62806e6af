"""results/index.html in a real headless browser (Debian's chromium; tests/browser/install.sh).

The page of the shared real smoke run must load, show every figure it links (decoded, non-zero
natural size: the page's own script counts them on <body>), log nothing to the console,
and leave a screenshot. A control page with a missing figure and a script error shows
that the same reading catches both.
"""
from __future__ import annotations

import re
import shutil
import struct
import subprocess
from pathlib import Path

import pytest

from granflow.report import page

pytestmark = pytest.mark.workflow


def chromium() -> str:
    exe = shutil.which("chromium")
    if exe is None:
        pytest.fail("chromium not found: `make test` installs it (tests/browser/install.sh)")
    return exe


def browse(html: Path, tmp_path: Path, *extra: str) -> tuple[str, list[str]]:
    """(DOM after load, console lines of the page) from headless chromium."""
    cmd = [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--enable-logging=stderr", "--v=0",
           f"--user-data-dir={tmp_path / 'chromium-profile'}", "--virtual-time-budget=5000",
           "--allow-file-access-from-files", *extra, html.resolve().as_uri()]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    console = [ln for ln in proc.stderr.splitlines() if "CONSOLE" in ln]
    return proc.stdout, console


def body_count(dom: str, key: str) -> int:
    m = re.search(rf'<body[^>]*\bdata-images-{key}="(\d+)"', dom)
    assert m, f"the page script did not run (no data-images-{key} on <body>)"
    return int(m.group(1))


def png_size(path: Path) -> tuple[int, int]:
    head = path.read_bytes()[:24]
    assert head[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return struct.unpack(">II", head[16:24])


@pytest.fixture(scope="module")
def results(smoke_run):
    """results/ of the shared smoke run (conftest.smoke_run)."""
    return smoke_run / "results"


def test_index_shows_every_figure(results, tmp_path):
    index = results / "index.html"
    text = index.read_text()
    cases = sorted(str(p.parent.relative_to(results / "runs")) for p in (results / "runs").glob("*/*/case.yaml"))
    expected = [f"runs/{c}/{f}" for c in cases for f in ("profiles.png", "thermo.png")]
    expected += [f"model/{f}" for f in ("parity.png", "predictions.png", "mu_I.png", "training.png")]
    expected += [f"solve/{c}.png" for c in cases]   # the steady solver beside each case's DEM
    for rel in expected:
        assert (results / rel).is_file() and f'src="{rel}"' in text, rel
    dom, console = browse(index, tmp_path, "--dump-dom")
    assert body_count(dom, "ok") == len(expected) == text.count("<img ")
    assert body_count(dom, "broken") == 0
    assert console == [], console
    shot = tmp_path / "index.png"
    browse(index, tmp_path, f"--screenshot={shot}", "--window-size=1400,2400")
    assert png_size(shot) == (1400, 2400) and shot.stat().st_size > 50_000
    print(f"screenshot of {index}: {shot}")


def test_broken_figure_and_script_error_are_caught(results, tmp_path):
    root = tmp_path / "results"
    case = sorted((results / "runs").glob("*/*/profiles.png"))[0].parent.relative_to(results / "runs")
    (root / "runs" / case).mkdir(parents=True)
    (root / "runs" / case / "profiles.png").write_bytes(b"not a png")  # present, undecodable
    shutil.copy(results / "runs" / case / "thermo.png", root / "runs" / case / "thermo.png")
    path = page.write(root, [str(case)])
    path.write_text(path.read_text().replace("</body>", "<script>undefinedFunction();</script></body>"))
    dom, console = browse(path, tmp_path, "--dump-dom")
    assert body_count(dom, "ok") == 1 and body_count(dom, "broken") == 1
    assert any("undefinedFunction" in ln for ln in console), console
