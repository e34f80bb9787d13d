"""`--report DIR`: one HTML page with each step's tables and plots (matplotlib PNGs)."""

from __future__ import annotations

import html
from pathlib import Path

import yaml

from rig.run_log import software_version


def write_report(directory: Path, outcome, config_path, still_to_come: list[str] | None = None) -> Path:
    """The page (index.html) and its plots; still_to_come: the steps not run yet (a report as each step ends)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory.mkdir(parents=True, exist_ok=True)
    parts = [f"<h1>Commissioning report: {html.escape(str(config_path))}</h1>",
             f"<p>rig {html.escape(software_version())}</p>"]
    if outcome.error:
        parts.append(f"<p style='color:#b00'><b>Stopped:</b> {html.escape(outcome.error)}</p>")
    elif still_to_come:
        parts.append(f"<p><b>In progress:</b> {len(outcome.results)} step(s) done; still to come: "
                     f"{html.escape(', '.join(still_to_come))}</p>")
    for result in outcome.results:
        parts.append(f"<h2>{html.escape(result.name)}</h2>")
        for title, headers, rows in result.tables:
            parts.append(f"<h3>{html.escape(title)}</h3><table border='1' cellpadding='4' cellspacing='0'>")
            parts.append("<tr>" + "".join(f"<th>{html.escape(str(h))}</th>" for h in headers) + "</tr>")
            for row in rows:
                parts.append("<tr>" + "".join(f"<td>{html.escape(str(v))}</td>" for v in row) + "</tr>")
            parts.append("</table>")
        for i, plot in enumerate(result.plots):
            name = f"{result.name}-{i}.png"
            fig, ax = plt.subplots(figsize=(7, 3.6))
            for label, x, y, style in plot.series:
                ax.plot(x, y, style, label=label, markersize=3)
            ax.set_title(plot.title)
            ax.set_xlabel(plot.xlabel)
            ax.set_ylabel(plot.ylabel)
            ax.grid(True, alpha=0.3)
            if len(plot.series) > 1:
                ax.legend(fontsize=7)
            fig.tight_layout()
            fig.savefig(directory / name, dpi=90)
            plt.close(fig)
            parts.append(f"<p><img src='{name}' alt='{html.escape(plot.title)}'></p>")
        if result.logs:
            parts.append("<p>logs: " + ", ".join(html.escape(Path(p).name) for p in result.logs) + "</p>")
    overlay = {k: v for k, v in outcome.calibration.items() if k != "commissioning"}
    parts.append("<h2>calibration overlay</h2><pre>" + html.escape(yaml.safe_dump(overlay, sort_keys=False)) + "</pre>")
    page = directory / "index.html"
    page.write_text("<!doctype html><meta charset='utf-8'><title>rig commission</title>"
                    "<body style='font-family:sans-serif;max-width:60em'>" + "\n".join(parts) + "</body>")
    return page
