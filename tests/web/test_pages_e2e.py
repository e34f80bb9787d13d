"""The pages in Debian's Chromium against a real `rig serve` and a real `rig emulate` (issue #20).

The service and the emulator run inside a private network namespace (the CAN traffic stays there);
the browser runs in the default namespace and reaches the service at 127.0.0.1 through
rig.netns.PortForward (tests/web/served_rig.py says why). Every page is screenshot into
build/web-screenshots/ (look at them), its accessibility tree checked for unlabelled controls, and
Tab walked through it.
"""

from __future__ import annotations

import json
import re
import time
from pathlib import Path

import numpy as np
import pytest

from logs.reader import read_run
from tests.system.rig_processes import last_valve_setpoint
from tests.web.browser import SCREENSHOTS, colour_count, tab_reaches_every_control, unlabelled_controls
from tests.web.served_rig import ServedRig

pytestmark = [pytest.mark.slow, pytest.mark.system, pytest.mark.netns, pytest.mark.realtime]

VIEWPORT = {"width": 1400, "height": 1800}   # tall: a screenshot shows the page as one sees it, sticky header on top
REVIEW_VIEWPORT = {"width": 1400, "height": 900}   # the viewer draws in software here: fewer pixels
MIN_COLOURS = 200


def sign_in(browser, served: ServedRig, role: str, path: str = "/", viewport: dict | None = None):
    page = browser.new_context(viewport=viewport or VIEWPORT).new_page()
    page.goto(served.base + path)
    page.get_by_label("Token").fill(served.token(role))
    page.get_by_role("button", name="Sign in").click()
    page.wait_for_function(f"document.body.dataset.role === '{role}'")
    return page


def shoot(page, name: str, locator=None) -> Path:
    """A screenshot kept for people to look at; not blank."""
    SCREENSHOTS.mkdir(parents=True, exist_ok=True)
    path = SCREENSHOTS / f"{name}.png"
    clip = locator.bounding_box(timeout=120_000) if locator is not None else None
    png = page.screenshot(path=str(path), clip=clip, timeout=120_000)
    assert colour_count(png) > MIN_COLOURS, f"{name}: a blank screenshot"
    return path


def check_page(page, name: str) -> None:
    shoot(page, name)
    assert unlabelled_controls(page) == [], f"{name}: controls without a label"
    assert tab_reaches_every_control(page) == [], f"{name}: controls Tab does not reach"


def chart_state(page) -> dict:
    return page.evaluate("() => ({...document.getElementById('live-chart').dataset})")


def start_from_form(page, duration_s: float) -> int:
    page.get_by_label("Kind").select_option("run")
    page.get_by_label("Duration [s]").fill(str(duration_s))
    page.get_by_role("button", name="Submit").click()
    page.wait_for_function("document.getElementById('start-result').dataset.jobId")
    return int(page.evaluate("document.getElementById('start-result').dataset.jobId"))


def test_operator_signs_in_starts_a_run_from_the_form_and_the_live_chart_follows_it(browser, served):
    page = sign_in(browser, served, "operator")
    assert page.evaluate("sessionStorage.getItem('rig.token')") == served.token("operator")
    assert served.token("operator") not in page.url
    served.wait_idle()
    job_id = start_from_form(page, 6.0)
    page.wait_for_function("Number(document.getElementById('live-chart').dataset.received) > 0", timeout=120_000)
    first = int(chart_state(page)["received"])
    # Grows while the run goes (25 Hz batches); waited for, not slept on: a loaded machine delays batches.
    page.wait_for_function(f"Number(document.getElementById('live-chart').dataset.received) > {first}",
                           timeout=60_000)
    shoot(page, "rig-page-running")
    job = served.wait_for_job_end(job_id)
    assert job["state"] == "succeeded", job
    page.wait_for_timeout(500)   # the last batch's frame
    chart = chart_state(page)
    run = read_run(served.data / "jobs" / str(job_id) / "run.mcap")
    position = run.cycles["position_m"]
    logged_last = float(position[np.isfinite(position)][-1])
    assert abs(float(chart["lastPosition"]) - logged_last) <= 1e-3, (chart, logged_last)
    # the ended job's chart stays as it is over the next polls (a poll that still named the job followed
    # it again and cleared the chart: one of ten tabs in bench/web.py showed 0 points)
    page.wait_for_timeout(2500)
    assert chart_state(page)["received"] == chart["received"], (chart_state(page), chart)
    page.context.close()


def test_estop_from_the_page_puts_the_valve_safe_and_the_key_does_too(browser, served):
    page = sign_in(browser, served, "operator")
    served.wait_idle()
    job_id = start_from_form(page, 30.0)
    page.wait_for_function("Number(document.getElementById('live-chart').dataset.received) > 50", timeout=120_000)
    page.get_by_role("button", name=re.compile("E-STOP")).click()
    page.wait_for_function("window.rigLastEstop && window.rigLastEstop.answered", timeout=30_000)
    estop = page.evaluate("window.rigLastEstop")
    clicked_at = estop["clickedAtMs"] / 1000   # the page's clock at the click (the same machine's)
    shoot(page, "rig-page-after-estop")
    job = served.wait_for_job_end(job_id)
    assert job["state"] == "cancelled", job
    log = served.data / "jobs" / str(job_id) / "run.mcap"
    control, setpoint, sent_at = last_valve_setpoint(log)
    assert control & 1 == 0 and setpoint == 0.0, (control, setpoint)   # disabled at the safe setpoint
    after_click_s = sent_at - clicked_at
    (SCREENSHOTS / "estop.json").write_text(json.dumps({"safe_setpoint_after_click_s": after_click_s,
                                                        "answer": estop["answer"]}))
    print(f"safe setpoint on the bus {after_click_s * 1e3:.1f} ms after the click")
    assert after_click_s > 0.0, (f"the safe setpoint went out {-after_click_s:.3f} s before the click: the run "
                                 f"had ended by itself ({job.get('trip') or job.get('reason')})")
    assert after_click_s < 5.0   # a guard against a hang; the figure itself is printed
    # the e-stop latched a fault: an operator clears it from the page; then the key e-stops the idle rig
    page.wait_for_function("document.getElementById('rig-state').dataset.state === 'fault'", timeout=30_000)
    page.get_by_role("button", name="Clear fault").click()
    page.wait_for_function("document.getElementById('rig-state').dataset.state !== 'fault'", timeout=30_000)
    page.keyboard.press("Escape")
    page.wait_for_function("document.getElementById('rig-state').dataset.state === 'fault'", timeout=30_000)
    page.get_by_role("button", name="Clear fault").click()
    page.wait_for_function("document.getElementById('rig-state').dataset.state !== 'fault'", timeout=30_000)
    # the job's page, after the fact, lists what the service kept: the stop, the safe command, the end
    page.goto(f"{served.base}/job.html?id={job_id}")
    page.wait_for_function("document.querySelectorAll('#events li').length > 2", timeout=30_000)
    events = page.locator("#events li").all_inner_texts()
    assert any(e.startswith("stop: stop requested: e-stop by ") for e in events), events
    assert any(e.startswith("safe: valve safe") for e in events), events
    assert events[-1].startswith("end: cancelled"), events
    page.context.close()


def test_a_viewer_sees_no_start_form_and_the_api_refuses_a_post(browser, served):
    page = sign_in(browser, served, "viewer")
    assert not page.locator("#start-section").is_visible()
    assert page.get_by_role("button", name="Submit").count() == 0
    assert page.get_by_role("button", name="Clear fault").count() == 0
    assert page.get_by_role("button", name=re.compile("E-STOP")).is_enabled()   # every token may e-stop
    status = page.evaluate("""async () => {
        const { post, ApiError } = await import('/js/api.js');
        try { await post('/api/jobs', { kind: 'run', duration_s: 1 }); return 201; }
        catch (e) { return e instanceof ApiError ? e.status : String(e); }
    }""")
    assert status == 403
    shoot(page, "rig-page-viewer")
    page.context.close()


def test_the_history_filter_shows_exactly_what_the_api_returns(browser, served):
    submitter = served.token("submitter")
    for _ in range(2):
        assert served.api("/api/jobs", submitter, "POST", {"kind": "simulate"})[0] == 201
    page = sign_in(browser, served, "viewer", "/jobs.html")
    for kind, state in (("run", ""), ("simulate", ""), ("", "cancelled"), ("run", "succeeded")):
        page.get_by_label("Kind").select_option(kind)
        page.get_by_label("State").select_option(state)
        page.get_by_role("button", name="Apply").click()
        query = "&".join(f"{k}={v}" for k, v in (("kind", kind), ("state", state)) if v)
        expected = [j["id"] for j in served.get(f"/api/jobs?{query}&limit=50", "viewer")["jobs"]]
        page.wait_for_function("(n) => document.querySelectorAll('#jobs tbody tr').length === n", arg=len(expected))
        shown = [int(i) for i in page.eval_on_selector_all("#jobs tbody tr", "rows => rows.map(r => r.dataset.jobId)")]
        assert shown == expected, (kind, state)
    assert served.get("/api/jobs?kind=run", "viewer")["jobs"], "no run job to filter (the tests above made them)"
    page.get_by_label("Kind").select_option("")
    page.get_by_label("State").select_option("")
    page.get_by_label("Controller").fill("eq16")
    page.get_by_label("Order").select_option("oldest")
    page.get_by_role("button", name="Apply").click()
    expected = [j["id"] for j in served.get("/api/jobs?controller=eq16&order=oldest&limit=50", "viewer")["jobs"]]
    assert expected, "no eq16 job (the service's config runs eq16)"
    page.wait_for_function("(first) => document.querySelector('#jobs tbody tr')?.dataset.jobId === String(first)",
                           arg=expected[0])
    shown = [int(i) for i in page.eval_on_selector_all("#jobs tbody tr", "rows => rows.map(r => r.dataset.jobId)")]
    assert shown == expected
    controllers = page.eval_on_selector_all("#jobs tbody tr td:nth-child(4)", "cells => cells.map(c => c.textContent)")
    assert set(controllers) == {"eq16"}, controllers
    page.context.close()


def _a_finished_run(served) -> dict:
    """The module's first run job, or one run now (that test may have been skipped by the real-time gate)."""
    runs = served.get("/api/jobs?kind=run&state=succeeded", "viewer")["jobs"]
    if not runs:
        served.wait_idle()
        status, job = served.api("/api/jobs", served.token("operator"), "POST", {"kind": "run", "duration_s": 2.0})
        assert status == 201, job
        ended = served.wait_for_job_end(job["id"])
        assert ended["state"] == "succeeded", ended
        runs = [ended]
    return served.get(f"/api/jobs/{runs[0]['id']}", "viewer")


def test_review_opens_the_recording_in_rerun_s_web_viewer(browser, served):
    job = _a_finished_run(served)
    page = sign_in(browser, served, "viewer", f"/job.html?id={job['id']}", REVIEW_VIEWPORT)
    page.set_default_timeout(180_000)   # drawing in software keeps the page's thread busy for seconds
    page.get_by_role("link", name=re.compile("Review run.mcap")).click()
    page.wait_for_url(re.compile(r"/review\.html\?"))
    page.wait_for_function("document.body && document.body.dataset.viewer", timeout=180_000)
    assert page.evaluate("document.body.dataset.viewer") == "loaded", page.locator("#status").text_content()
    page.wait_for_timeout(6000)   # the viewer lays out the blueprint and draws
    shoot(page, "review-canvas", page.locator("#viewer-canvas"))
    assert not page.evaluate("window.rigViewer.handle.has_panicked()")
    page.context.close()


def answer_questions_until_done(page, served, job_id: int, timeout_s: float = 900.0) -> dict:
    """The job's page as an operator: confirm each "about to move" question as it comes."""
    from rig.service.scheduler import FINAL

    page.goto(f"{served.base}/job.html?id={job_id}")
    asked = 0
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = served.get(f"/api/jobs/{job_id}")
        if job["state"] in FINAL:
            return {**job, "questions_answered": asked}
        question = page.locator("#question")
        if question.is_visible():
            assert page.locator("#question-text").text_content().startswith("about to move")
            if asked == 0:
                shoot(page, "job-page-question")
            page.get_by_role("button", name="Confirm").click()
            asked += 1
            page.wait_for_function("document.getElementById('question').hidden", timeout=60_000)
        page.wait_for_timeout(300)
    raise TimeoutError(f"commissioning job {job_id} did not end within {timeout_s:.0f} s")


def test_commissioning_questions_are_answered_on_the_job_page_and_the_history_shows_both(browser, served):
    operator = served.token("operator")
    page = sign_in(browser, served, "operator")
    ids = []
    for _ in range(2):
        status, job = served.api("/api/jobs", operator, "POST", {"kind": "commission", "step": "valve", "sim": True})
        assert status == 201, job
        ids.append(job["id"])
        end = answer_questions_until_done(page, served, job["id"])
        assert end["state"] == "succeeded", end
    page.context.close()
    page = sign_in(browser, served, "viewer", "/calibration.html")
    page.wait_for_function("document.querySelectorAll('#calibration tbody tr').length >= 2")
    rows = page.eval_on_selector_all("#calibration tbody tr", "rows => rows.map(r => r.dataset.jobId)")
    assert [int(r) for r in rows[-2:]] == ids
    for key in ("plant.valve.null_offset_m", "plant.valve.dead_band_m"):
        cells = page.eval_on_selector_all(f"#calibration td[data-key='{key}']", "cells => cells.map(c => c.textContent)")
        assert len(cells) >= 2, key
        assert "(" in cells[-1], key   # the change since the previous one
    assert page.locator("#calibration-plots canvas").count() >= 2   # each quantity over time
    shoot(page, "calibration-history")
    page.context.close()


def test_a_commissioning_report_grows_on_the_job_page_as_each_step_completes(browser, served):
    """`all` in simulation: while the valve step asks, the page's report already has the bus and sensors
    steps and says what is still to come; cancelled from the question, the page shows the final report."""
    operator = served.token("operator")
    page = sign_in(browser, served, "operator")
    status, job = served.api("/api/jobs", operator, "POST", {"kind": "commission", "step": "all", "sim": True})
    assert status == 201, job
    page.goto(f"{served.base}/job.html?id={job['id']}")
    page.wait_for_function("!document.getElementById('question').hidden", timeout=120_000)
    report = page.frame_locator("#report")
    report.locator("h2", has_text="sensors").wait_for(timeout=60_000)
    assert report.locator("h2", has_text="bus").count() == 1
    assert "still to come: valve, stroke, friction, tune" in report.locator("body").inner_text()
    shoot(page, "job-page-commissioning-step-by-step")
    page.get_by_role("button", name="Cancel the job").click()
    report.locator("text=Stopped:").wait_for(timeout=60_000)   # the end's report replaced the partial one
    assert served.wait_for_job_end(job["id"])["state"] == "cancelled"
    page.context.close()


@pytest.mark.parametrize("path, name", [
    ("/", "rig"), ("/jobs.html", "jobs"), ("/job.html?id=FIRST_RUN", "job"), ("/calibration.html", "calibration"),
    ("/trends.html?key=max_abs_error_m&kind=run", "trends"),
])
def test_every_page_looks_right_is_labelled_and_keyboard_reachable(browser, served, path, name):
    if "FIRST_RUN" in path:
        path = path.replace("FIRST_RUN", str(_a_finished_run(served)["id"]))
    page = sign_in(browser, served, "operator", path)
    page.wait_for_timeout(1500)   # its first requests answered
    check_page(page, f"page-{name}")
    page.context.close()


def test_the_sign_in_page_refuses_a_wrong_token_and_is_labelled(browser, served):
    page = browser.new_context(viewport=VIEWPORT).new_page()
    page.goto(served.base + "/")
    page.get_by_label("Token").fill("rig_not-a-token")
    page.get_by_role("button", name="Sign in").click()
    page.wait_for_function("document.getElementById('signin-error').textContent.includes('not valid')")
    assert page.evaluate("sessionStorage.getItem('rig.token')") is None
    check_page(page, "page-sign-in")
    page.context.close()
