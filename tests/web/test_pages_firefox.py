"""The pages in Debian's Firefox ESR (WebDriver BiDi, tests/web/firefox.py) against a real `rig serve` and a
real `rig emulate` in a private network namespace, as tests/web/test_pages_e2e.py does in Chromium: sign in,
every page drawn without a console error, the live chart following a run to its last logged position.
Screenshots go to build/web-screenshots/firefox-*.png.
"""

from __future__ import annotations

import json
from collections.abc import Iterator

import numpy as np
import pytest

from logs.reader import read_run
from tests.web.browser import SCREENSHOTS, colour_count
from tests.web.firefox import Firefox, unavailable_reason
from tests.web.served_rig import ServedRig
from tests.web.test_pages_e2e import MIN_COLOURS, _a_finished_run

pytestmark = [pytest.mark.slow, pytest.mark.system, pytest.mark.netns, pytest.mark.realtime]

PAGES = ("/", "/jobs.html", "/job.html?id={run}", "/calibration.html", "/trends.html?key=max_abs_error_m&kind=run")


@pytest.fixture(scope="module")
def firefox() -> Iterator[Firefox]:
    reason = unavailable_reason()
    if reason:
        pytest.skip(reason)
    browser = Firefox()
    try:
        yield browser
    finally:
        browser.close()


def sign_in(firefox: Firefox, served: ServedRig, role: str, path: str = "/") -> None:
    """The sign-in form as a person uses it: the token typed into the field, the button pressed."""
    firefox.goto(served.base + path)
    firefox.evaluate("sessionStorage.clear()")     # signed out: the form again
    firefox.goto(served.base + path)
    firefox.wait_for("document.getElementById('token-input')")
    firefox.evaluate(f"""(() => {{
        const input = document.getElementById('token-input');
        input.value = {json.dumps(served.token(role))};
        input.dispatchEvent(new Event('input', {{bubbles: true}}));
        document.querySelector('#signin button[type=submit]').click();
    }})()""")
    firefox.wait_for(f"document.body.dataset.role === '{role}'")


def shoot(firefox: Firefox, name: str) -> None:
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    png = firefox.screenshot()
    (SCREENSHOTS / f"firefox-{name}.png").write_bytes(png)
    assert colour_count(png) > MIN_COLOURS, f"{name}: the screenshot is blank"


def test_firefox_signs_in_and_draws_every_page_without_a_console_error(firefox, served) -> None:
    run = _a_finished_run(served)
    firefox.errors.clear()
    sign_in(firefox, served, "operator")
    for path in PAGES:
        firefox.goto(served.base + path.format(run=run["id"]))   # the token stays in the tab's session storage
        firefox.wait_for("document.body.dataset.role === 'operator'")
        firefox.evaluate("new Promise((done) => setTimeout(done, 1500))")   # its first requests answered
        shoot(firefox, path.strip("/").split(".")[0] or "rig")
        if path.startswith("/job.html"):   # the recording's plots say what they hold
            firefox.wait_for("document.getElementById('plots-summary').textContent.startsWith('t = ')")
    assert firefox.errors == [], firefox.errors
    assert firefox.evaluate("sessionStorage.getItem('rig.token')") == served.token("operator")


def test_firefox_follows_a_run_on_the_live_chart_to_its_last_logged_position(firefox, served) -> None:
    sign_in(firefox, served, "viewer")
    served.wait_idle()
    status, job = served.api("/api/jobs", served.token("operator"), "POST", {"kind": "run", "duration_s": 4.0})
    assert status == 201, job
    firefox.wait_for("Number(document.getElementById('live-chart').dataset.received) > 0")
    first = int(firefox.evaluate("document.getElementById('live-chart').dataset.received"))
    firefox.wait_for(f"Number(document.getElementById('live-chart').dataset.received) > {first}")
    ended = served.wait_for_job_end(job["id"])
    assert ended["state"] == "succeeded", ended
    firefox.evaluate("new Promise((done) => setTimeout(done, 1000))")   # the last batch's frame
    chart = firefox.evaluate("({...document.getElementById('live-chart').dataset})")
    position = read_run(served.data / "jobs" / str(job["id"]) / "run.mcap").cycles["position_m"]
    logged_last = float(position[np.isfinite(position)][-1])
    assert abs(float(chart["lastPosition"]) - logged_last) <= 1e-3, (chart, logged_last)
    shoot(firefox, "rig-after-run")
    assert firefox.errors == [], firefox.errors
