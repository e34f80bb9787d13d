from __future__ import annotations

import mimetypes
from collections.abc import Iterator

import pytest

from tests.web.browser import CHROMIUM, CHROMIUM_ARGS, WEB_ROOT, unavailable_reason

ORIGIN = "http://rig.test"  # never resolved: every request to it is answered by the route below


@pytest.fixture(scope="module")
def browser() -> Iterator:
    reason = unavailable_reason()
    if reason:
        pytest.skip(reason)
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield browser
        browser.close()


@pytest.fixture(scope="module")
def served(tmp_path_factory) -> Iterator:
    """A real `rig serve` beside a real `rig emulate` in a private network namespace (one per module)."""
    from tests.system.conftest import namespace_or_skip
    from tests.web.served_rig import start_served_rig

    with namespace_or_skip() as ns:
        rig = start_served_rig(ns, tmp_path_factory.mktemp("served"))
        try:
            yield rig
        finally:
            rig.forward.close()


@pytest.fixture
def static_page(browser) -> Iterator:
    """A page whose origin serves rig/service/web from disk (no server: the tests' own route)."""
    context = browser.new_context()
    page = context.new_page()

    def serve(route) -> None:
        path = route.request.url.removeprefix(ORIGIN).split("?")[0].lstrip("/") or "index.html"
        file = (WEB_ROOT / path).resolve()
        if WEB_ROOT not in file.parents or not file.is_file():
            route.fulfill(status=404, body="not found")
            return
        route.fulfill(status=200, body=file.read_bytes(), content_type=mimetypes.guess_type(file.name)[0] or "text/plain")

    page.route(f"{ORIGIN}/**", serve)
    yield page
    context.close()
