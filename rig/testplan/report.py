"""The HTML report of a plan: the verdict table and, per case, a plot and links to its log.

Static files only (index.html and PNGs made with matplotlib's Agg backend), so
the report opens from a CI artifact or a file system without a server.
"""

from __future__ import annotations

import datetime as dt
import html
import os
from collections.abc import Sequence
from pathlib import Path

from rig.run_log import software_version
from rig.testplan.engine import count, table_rows
from rig.testplan.verdict import CaseResult, Verdict

_COLOURS = {Verdict.PASS: "#1a7f37", Verdict.FAIL: "#cf222e", Verdict.ERROR: "#8250df", Verdict.SKIPPED: "#6e7781"}

_STYLE = """
body { font-family: sans-serif; margin: 1.5em; color: #1f2328; }
table { border-collapse: collapse; font-size: 0.9em; }
th, td { border: 1px solid #d0d7de; padding: 0.25em 0.6em; text-align: left; vertical-align: top; }
th { background: #f6f8fa; }
td.verdict { color: white; font-weight: bold; }
section { margin-top: 2em; border-top: 1px solid #d0d7de; }
li.fail { color: #cf222e; } li.pass { color: #1a7f37; }
img { max-width: 100%; border: 1px solid #d0d7de; }
"""


def plot_case(result: CaseResult, path: Path) -> Path | None:
    """Position and reference, error, and the valve command over time (None without a trace)."""
    trace = result.trace
    if not trace.get("t_s"):
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = trace["t_s"]
    fig, (top, middle, bottom) = plt.subplots(3, 1, figsize=(8, 6.4), dpi=80, sharex=True)
    top.plot(t, trace.get("theta1_m", []), label="reference", color="#6e7781", linestyle="--")
    top.plot(t, trace.get("position_m", []), label="position", color="#0969da")
    top.set_ylabel("position [m]")
    top.legend(loc="best", fontsize=8)
    middle.plot(t, [e * 1e3 for e in trace.get("error_m", [])], color="#cf222e")
    middle.axhline(0.0, color="#d0d7de", linewidth=0.8)
    middle.set_ylabel("error [mm]")
    for key, label, colour in (("sent_a_m", "valve A sent", "#1a7f37"), ("sent_b_m", "valve B sent", "#bf8700"),
                               ("spool_actual_a_m", "valve A actual", "#8250df")):
        if trace.get(key):
            bottom.plot(t, [u * 1e3 for u in trace[key]], label=label, color=colour, linewidth=1.0)
    bottom.set_ylabel("spool [mm]")
    bottom.set_xlabel("t [s]")
    bottom.legend(loc="best", fontsize=8)
    title = f"{result.name}: {result.verdict.value.upper()}" + (f" (trip: {result.trip})" if result.trip else "")
    top.set_title(title[:110], fontsize=10)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_report(directory: str | Path, plan_name: str, target: str, results: Sequence[CaseResult],
                 wall_s: float) -> Path:
    directory = Path(directory)
    (directory / "plots").mkdir(parents=True, exist_ok=True)
    counts = count(results)
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>rig test {html.escape(plan_name)}</title>",
             f"<style>{_STYLE}</style></head><body>",
             f"<h1>rig test {html.escape(plan_name)} <small>--target {html.escape(target)}</small></h1>",
             f"<p>{dt.datetime.now().isoformat(timespec='seconds')}: {counts['tests']} cases, {counts['passed']} passed, "
             f"{counts['failed']} failed, {counts['errors']} errors, {counts['skipped']} skipped, "
             f"{wall_s:.1f} s; rig {html.escape(software_version())}.</p>",
             _table(results)]
    for result in results:
        parts.append(_section(directory, result))
    parts.append("</body></html>")
    index = directory / "index.html"
    index.write_text("\n".join(parts))
    return index


def _anchor(result: CaseResult) -> str:
    return f"case-{result.index}"


def _table(results: Sequence[CaseResult]) -> str:
    rows = table_rows(results)
    head = "".join(f"<th>{html.escape(h)}</th>" for h in rows[0])
    body = []
    for result, row in zip(results, rows[1:], strict=True):
        cells = [f"<td><a href='#{_anchor(result)}'>{html.escape(row[0])}</a></td>",
                 f"<td class='verdict' style='background:{_COLOURS[result.verdict]}'>{row[1]}</td>"]
        cells += [f"<td>{html.escape(cell)}</td>" for cell in row[2:]]
        body.append("<tr>" + "".join(cells) + "</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def _section(directory: Path, result: CaseResult) -> str:
    out = [f"<section id='{_anchor(result)}'><h2>{html.escape(result.name)} "
           f"<span style='color:{_COLOURS[result.verdict]}'>{result.verdict.value.upper()}</span></h2>"]
    if result.skipped:
        out.append(f"<p>skipped: {html.escape(result.skipped)}</p>")
    if result.checks:
        out.append("<ul>" + "".join(f"<li class='{'pass' if c.passed else 'fail'}'>{html.escape(c.name)}: "
                                    f"{html.escape(c.message)}</li>" for c in result.checks) + "</ul>")
    if result.log_path:
        log = Path(result.log_path)
        links = [f"<a href='{html.escape(_relative(log, directory))}'>log ({log.name})</a>"]
        config = log.parent / "config.yaml"
        if config.exists():
            links.append(f"<a href='{html.escape(_relative(config, directory))}'>config</a>")
        out.append(f"<p>{' | '.join(links)} &mdash; review: <code>rig review {html.escape(str(log))}</code></p>")
    plot = plot_case(result, directory / "plots" / f"{_anchor(result)}.png")
    if plot is not None:
        out.append(f"<img src='plots/{plot.name}' alt='position, error and valve command of {html.escape(result.name)}'>")
    if result.output and result.verdict in (Verdict.FAIL, Verdict.ERROR):
        out.append(f"<pre>{html.escape(result.output)}</pre>")
    out.append("</section>")
    return "\n".join(out)


def _relative(path: Path, directory: Path) -> str:
    return os.path.relpath(path.resolve(), directory.resolve())
