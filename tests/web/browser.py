"""Debian's Chromium driven by Playwright (its own browser download cannot work here), headless."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
    "--enable-unsafe-swiftshader",  # WebGL2 on the CPU for Rerun's viewer (no GPU here)
]
WEB_ROOT = Path(__file__).resolve().parents[2] / "rig" / "service" / "web"
SCREENSHOTS = Path(__file__).resolve().parents[2] / "build" / "web-screenshots"


CONTROL_ROLES = ("button", "link", "textbox", "combobox", "checkbox", "spinbutton", "radio", "slider", "listbox",
                 "searchbox", "switch", "tab", "menuitem")
_UNNAMED = re.compile(r"^\s*- (" + "|".join(CONTROL_ROLES) + r")(\s*\[[^\]]*\])*\s*:?\s*$")


def unavailable_reason() -> str | None:
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return "the python package playwright is not installed (pip install -e '.[dev]')"
    if not Path(CHROMIUM).exists() and shutil.which("chromium") is None:
        return "Debian's chromium is not installed (tools/install-system-deps)"
    return None


def colour_count(png: bytes) -> int:
    """Distinct colours of a screenshot (a blank page has one or two)."""
    import io

    import numpy as np
    from PIL import Image

    pixels = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).reshape(-1, 3)
    return int(np.unique(pixels[:, 0].astype(np.uint32) << 16 | pixels[:, 1].astype(np.uint32) << 8 | pixels[:, 2]).size)


def unlabelled_controls(page) -> list[str]:
    """Lines of the page's accessibility snapshot that name a control's role without a name."""
    return [line for line in page.locator("body").aria_snapshot().splitlines() if _UNNAMED.match(line)]


def tab_reaches_every_control(page, presses: int = 150) -> list[str]:
    """The controls in view that pressing Tab never focused (as tag#id and the start of their text)."""
    page.evaluate("""() => {
        window.__focused = new Set();
        document.addEventListener('focusin', (e) => window.__focused.add(e.target), true);
        if (document.activeElement) document.activeElement.blur();
    }""")
    for _ in range(presses):
        page.keyboard.press("Tab")
    return page.evaluate("""() => [...document.querySelectorAll('a[href], button, input, select, textarea, [tabindex]')]
        .filter((e) => !e.disabled && e.tabIndex >= 0 && e.getClientRects().length
                && getComputedStyle(e).visibility !== 'hidden' && !window.__focused.has(e))
        .map((e) => `${e.tagName.toLowerCase()}#${e.id} ${e.textContent.trim().slice(0, 30)}`)""")
