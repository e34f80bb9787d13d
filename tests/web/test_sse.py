"""The pages' event-stream reader (fetch + ReadableStream, so the bearer header goes along)."""

from __future__ import annotations

import json

from tests.web.conftest import ORIGIN

EVENTS = (
    ": a comment\n"
    "event: state\ndata: {\"state\": \"running\"}\n\n"
    "event: cycles\r\ndata: {\"t_s\": [0.0, 0.02],\r\ndata:  \"position\": [0.1, 0.2]}\r\n\r\n"
    "id: 7\nevent: event\ndata: {\"kind\": \"trip\"}\n\n"
    "data: plain\n\n"
    "event: state\ndata: unfinished"  # no blank line: never dispatched
)
EXPECTED = [
    {"type": "state", "data": "{\"state\": \"running\"}", "id": ""},
    {"type": "cycles", "data": "{\"t_s\": [0.0, 0.02],\n \"position\": [0.1, 0.2]}", "id": ""},
    {"type": "event", "data": "{\"kind\": \"trip\"}", "id": "7"},
    {"type": "message", "data": "plain", "id": "7"},
]


def _open(page) -> None:
    page.goto(f"{ORIGIN}/vendor/uplot/README")


def test_parser_gives_the_same_events_whatever_the_chunking(static_page):
    _open(static_page)
    results = static_page.evaluate(
        """async (text) => {
            const { EventStreamParser } = await import('/js/sse.js');
            const runs = [];
            for (let cut = 0; cut <= text.length; cut++) {
                const got = [];
                const parser = new EventStreamParser((e) => got.push(e));
                parser.push(text.slice(0, cut));
                parser.push(text.slice(cut));
                runs.push(got);
            }
            const single = [];
            const bytewise = new EventStreamParser((e) => single.push(e));
            for (const ch of text) bytewise.push(ch);
            runs.push(single);
            return runs;
        }""",
        EVENTS,
    )
    assert len(results) == len(EVENTS) + 2
    for got in results:
        assert got == EXPECTED


def test_reader_sends_the_bearer_header_and_no_token_in_the_url(static_page):
    seen = {}

    def live(route) -> None:
        seen["url"] = route.request.url
        seen["headers"] = route.request.headers
        route.fulfill(status=200, body=EVENTS, content_type="text/event-stream")

    static_page.route(f"{ORIGIN}/api/jobs/3/live", live)
    _open(static_page)
    got = static_page.evaluate(
        """async () => {
            sessionStorage.setItem('rig.token', 'secret-token-value');
            const { readEventStream } = await import('/js/sse.js');
            const { authHeaders } = await import('/js/api.js');
            const events = [];
            const code = await readEventStream('/api/jobs/3/live', { headers: authHeaders(), onEvent: (e) => events.push(e) });
            return { code, events };
        }"""
    )
    assert got["code"] == 200
    assert got["events"] == EXPECTED
    assert seen["headers"]["authorization"] == "Bearer secret-token-value"
    assert seen["headers"]["accept"] == "text/event-stream"
    assert "secret" not in seen["url"]


def test_cycles_batches_column_and_row_wise_give_the_same_columns(static_page):
    _open(static_page)
    columns = static_page.evaluate(
        """async () => {
            const { batchColumns } = await import('/js/chart.js');
            const cols = { t_s: [0, 0.02], reference: [0.1, 0.2], position: [0.11, 0.19], pressure_a: [3e5, 3.1e5],
                           pressure_b: [2e5, 2.1e5], command: [1e-4, -1e-4] };
            const rows = cols.t_s.map((t, i) => Object.fromEntries(Object.entries(cols).map(([k, v]) => [k, v[i]])));
            return [batchColumns(cols), batchColumns(rows), batchColumns({ cycles: rows })];
        }"""
    )
    assert columns[0] == columns[1] == columns[2]
    assert [round(e, 9) for e in columns[0]["error"]] == [0.01, -0.01]
    json.dumps(columns)
