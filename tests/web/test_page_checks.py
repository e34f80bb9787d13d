"""The browser tests' own checks can fail: an unlabelled control and one Tab cannot reach are found."""

from __future__ import annotations

from tests.web.browser import tab_reaches_every_control, unlabelled_controls

PAGE = """<body>
  <label for="named">Named</label><input id="named">
  <input id="anonymous">
  <button type="button">Go</button><button type="button" id="empty"></button>
  <select id="choice"><option>x</option></select>
  <a href="#somewhere"></a>
  <button type="button" id="skipped" tabindex="-1">not in the tab order</button>
  <div id="reachable" tabindex="0">focusable</div>
</body>"""


def test_unlabelled_controls_are_found(static_page):
    static_page.set_content(PAGE)
    found = unlabelled_controls(static_page)
    assert sorted(line.strip().split()[1].rstrip(":") for line in found) == ["button", "combobox", "link", "textbox"]


def test_a_labelled_page_has_none(static_page):
    static_page.set_content('<body><label for="a">A</label><input id="a"><button type="button">Go</button></body>')
    assert unlabelled_controls(static_page) == []


def test_tab_walk_finds_what_it_never_focused(static_page):
    static_page.set_content(PAGE)
    assert tab_reaches_every_control(static_page, presses=20) == []   # tabindex=-1 is out of the walk by design
    static_page.set_content(PAGE.replace('id="reachable" tabindex="0"', 'id="reachable" tabindex="0" hidden'))
    missed = tab_reaches_every_control(static_page, presses=2)
    assert missed and all(m.split()[0] in {"select#choice", "a#", "button#empty", "input#anonymous", "button#"} for m in missed)
