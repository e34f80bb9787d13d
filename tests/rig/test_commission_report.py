"""The commissioning report read back: every table's every column says something (no blank column)."""

from __future__ import annotations

import io
from html.parser import HTMLParser
from pathlib import Path

import pytest

from rig.commission.runner import commission
from tests.rig.test_commission_sim import write_config


class Tables(HTMLParser):
    """Each <table> of a page as rows of cell texts (header row included), under its <h3> title."""

    def __init__(self) -> None:
        super().__init__()
        self.tables: list[tuple[str, list[list[str]]]] = []
        self._title = ""
        self._in_title = False
        self._cell: list[str] | None = None

    def handle_starttag(self, tag: str, attrs) -> None:
        if tag == "h3":
            self._in_title, self._title = True, ""
        elif tag == "table":
            self.tables.append((self._title, []))
        elif tag == "tr":
            self.tables[-1][1].append([])
        elif tag in ("td", "th"):
            self._cell = []

    def handle_endtag(self, tag: str) -> None:
        if tag == "h3":
            self._in_title = False
        elif tag in ("td", "th") and self._cell is not None:
            self.tables[-1][1][-1].append("".join(self._cell).strip())
            self._cell = None

    def handle_data(self, data: str) -> None:
        if self._in_title:
            self._title += data
        if self._cell is not None:
            self._cell.append(data)


def blank_columns(page: Path) -> list[str]:
    parser = Tables()
    parser.feed(page.read_text())
    assert parser.tables, "the report has no table"
    blank = []
    for title, rows in parser.tables:
        header, body = rows[0], rows[1:]
        assert body, f"table {title!r} has no rows"
        for i, name in enumerate(header):
            if not name or not any(row[i] for row in body):
                blank.append(f"{title!r} column {i + 1} ({name!r})")
    return blank


def commissioned_report(tmp_path: Path, steps: list[str]) -> tuple[Path, list[str]]:
    config = write_config(tmp_path)
    outcome = commission(config, [], steps, tmp_path / "rig.calibration.yaml", sim=True, assume_yes=True,
                         progress=False, report_dir=tmp_path / "report", out=io.StringIO())
    assert outcome.error is None, outcome.error
    return tmp_path / "report" / "index.html", [r.name for r in outcome.results]


def test_bus_and_sensors_tables_have_no_blank_column(tmp_path: Path) -> None:
    page, done = commissioned_report(tmp_path, ["bus", "sensors"])
    assert done == ["bus", "sensors"]
    assert blank_columns(page) == []


@pytest.mark.slow
def test_every_steps_tables_have_no_blank_column(tmp_path: Path) -> None:
    page, done = commissioned_report(tmp_path, ["bus", "sensors", "valve", "stroke", "friction", "tune"])
    assert len(done) == 6
    assert blank_columns(page) == []


def test_a_blank_column_is_seen(tmp_path: Path) -> None:
    page = tmp_path / "index.html"
    page.write_text("<h3>t</h3><table><tr><th>a</th><th></th></tr><tr><td>1</td><td> </td></tr></table>")
    assert blank_columns(page) == ["'t' column 2 ('')"]
