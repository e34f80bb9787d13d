"""The HTML report opens in headless Chromium with its plots (a screenshot that is not blank)."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from rig.cli import main

ROOT = Path(__file__).resolve().parents[2]
PLAN_BLUE = (0x09, 0x69, 0xDA)     # the position trace's colour in rig.testplan.report.plot_case


def chromium() -> str | None:
    return shutil.which("chromium") or shutil.which("chromium-browser") or shutil.which("google-chrome")


@pytest.mark.slow
@pytest.mark.skipif(chromium() is None, reason="no chromium (Debian: apt-get install chromium; tools/install-system-deps)")
def test_report_opens_in_headless_chromium_with_its_plots(tmp_path: Path) -> None:
    from PIL import Image

    report = tmp_path / "report"
    code = main(["test", str(ROOT / "plans" / "paper.yaml"), "--only", "eq16", "--only", "eq16_fs45",
                 "--out", str(tmp_path / "runs"), "--report", str(report)])
    assert code == 0
    shot = tmp_path / "shot.png"
    done = subprocess.run(
        [chromium(), "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         f"--user-data-dir={tmp_path / 'profile'}", "--hide-scrollbars", "--window-size=1000,1400",
         f"--screenshot={shot}", (report / "index.html").as_uri()],
        capture_output=True, text=True, timeout=180)
    assert shot.exists(), done.stderr[-2000:]
    image = Image.open(shot).convert("RGB")
    assert image.size == (1000, 1400)
    pixels = np.asarray(image, dtype=int).reshape(-1, 3)
    non_white = float(np.mean(pixels.sum(axis=1) < 720))
    assert non_white > 0.03, f"only {non_white:.1%} of the page is not white: blank?"
    assert len(np.unique(pixels, axis=0)) > 200               # text, table colours and anti-aliased plot lines
    # The first plot is in view: its position trace (blue) was drawn from the PNG the page links.
    blue = int(np.sum(np.all(np.abs(pixels - np.array(PLAN_BLUE)) < 40, axis=1)))
    assert blue > 200, f"{blue} pixels of the plot's blue: the plot image did not load"
    image.save(tmp_path / "checked.png")
