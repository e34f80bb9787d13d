"""Live-view cost (issue #20): the loop's lateness with 10 browser tabs on the rig page vs none.

Starts a real `rig serve` beside a real `rig emulate` in a private network namespace (as the
browser tests do, tests/web/served_rig.py), then alternates, in one sitting, run jobs with no page
open and run jobs with TABS tabs of Debian's Chromium on the rig page (each following the live
stream and redrawing its strip charts). Prints each run's lateness p99 and p99.9 (from the job's
summary) and the ratio of the medians (goal: <= 1.2).

    .venv/bin/python -m bench.web [--tabs 10] [--pairs 3] [--seconds 8]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def run_job(served, seconds: float) -> dict:
    status, job = served.api("/api/jobs", served.token("operator"), "POST", {"kind": "run", "duration_s": seconds})
    if status != 201:
        raise RuntimeError(f"submit refused: {status} {job}")
    end = served.wait_for_job_end(job["id"], timeout_s=300)
    if end["state"] != "succeeded":
        raise RuntimeError(f"job {job['id']} {end['state']}: {end.get('reason')}")
    return end["summary"]


def open_tabs(browser, served, tabs: int) -> list:
    from tests.web.test_pages_e2e import sign_in

    pages = [sign_in(browser, served, "viewer") for _ in range(tabs)]
    return pages


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="bench.web", description=__doc__.splitlines()[0])
    parser.add_argument("--tabs", type=int, default=10)
    parser.add_argument("--pairs", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=8.0, help="each run job's length")
    args = parser.parse_args(argv)

    from playwright.sync_api import sync_playwright

    from rig.netns import network_namespace
    from rig.service.child import LIVE_SAMPLE_HZ
    from tests.web.browser import CHROMIUM, CHROMIUM_ARGS
    from tests.web.served_rig import start_served_rig

    rows: list[tuple[str, float, float, int]] = []
    with tempfile.TemporaryDirectory(prefix="bench-web-") as tmp, network_namespace() as ns:
        served = start_served_rig(ns, Path(tmp))
        try:
            with sync_playwright() as playwright:
                browser = playwright.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
                for pair in range(args.pairs):
                    for tabs in ((0, args.tabs) if pair % 2 == 0 else (args.tabs, 0)):
                        pages = open_tabs(browser, served, tabs)
                        time.sleep(1.0)
                        served.wait_idle()
                        summary = run_job(served, args.seconds)
                        seen = [p.evaluate("({...document.getElementById('live-chart').dataset, "
                                           "visible: document.visibilityState})") for p in pages]
                        received = [int(s["received"]) for s in seen]
                        frames = [int(s.get("frames") or 0) for s in seen]
                        for page in pages:
                            page.context.close()
                        rows.append((f"{tabs} tabs", summary["lateness_p99_s"], summary["lateness_p999_s"],
                                     min(received) if received else 0))
                        if pages:
                            # redraws per second of live data (its samples come at LIVE_SAMPLE_HZ)
                            rates = [f / (r / LIVE_SAMPLE_HZ) for f, r in zip(frames, received, strict=True) if r] or [0.0]
                            draw_ms = [float(s.get("drawMs") or 0) / max(1, int(s.get("frames") or 0)) for s in seen]
                            print(f"         tabs: points received {min(received)}..{max(received)}, frames drawn "
                                  f"{min(frames)}..{max(frames)} ({min(rates):.1f}..{max(rates):.1f} per second of "
                                  f"data, {statistics.median(draw_ms):.1f} ms each), visible "
                                  f"{sum(s['visible'] == 'visible' for s in seen)} of {len(seen)}", flush=True)
                        print(f"pair {pair + 1}: {tabs:2d} tabs  p99 {summary['lateness_p99_s'] * 1e6:8.1f} us  "
                              f"p99.9 {summary['lateness_p999_s'] * 1e6:8.1f} us", flush=True)
                browser.close()
        finally:
            served.forward.close()
    print()
    print(f"{'':10} {'runs':>5} {'p99 median [us]':>16} {'p99.9 median [us]':>18} {'fewest points a tab got':>24}")
    medians = {}
    for label in ("0 tabs", f"{args.tabs} tabs"):
        mine = [r for r in rows if r[0] == label]
        p99 = statistics.median(r[1] for r in mine)
        p999 = statistics.median(r[2] for r in mine)
        medians[label] = (p99, p999)
        fewest = min(r[3] for r in mine)
        print(f"{label:10} {len(mine):5d} {p99 * 1e6:16.1f} {p999 * 1e6:18.1f} {fewest if label != '0 tabs' else '':>24}")
    none, many = medians["0 tabs"], medians[f"{args.tabs} tabs"]
    print(f"ratio {args.tabs} tabs / none: p99 {many[0] / none[0]:.2f}, p99.9 {many[1] / none[1]:.2f} (goal p99 <= 1.2)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
