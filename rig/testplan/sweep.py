"""`rig sweep`: a matrix over numeric keys as a table (CSV) and a plot of one figure.

Two keys (x, y): a heatmap per combination of the remaining matrix keys (small
multiples). One key: a line per combination of the remaining keys.
"""

from __future__ import annotations

import csv
import itertools
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from rig.config import ConfigError
from rig.testplan.plan import FIGURES
from rig.testplan.verdict import CaseResult, show


def matrix_keys(results: Sequence[CaseResult]) -> list[str]:
    keys: list[str] = []
    for result in results:
        for key, _ in result.matrix_values:
            if key not in keys:
                keys.append(key)
    return keys


def write_table(path: str | Path, results: Sequence[CaseResult]) -> Path:
    """One row per case: its matrix values, every figure, the trip and the verdict."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    keys = matrix_keys(results)
    figures = [f for f in FIGURES if any(f in r.summary for r in results)]
    with path.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(["case", "scenario", *keys, *figures, "trip", "verdict", "failed", "log"])
        for r in results:
            values = dict(r.matrix_values)
            writer.writerow([r.name, r.scenario, *(values.get(k, "") for k in keys),
                             *(_cell(r.summary.get(f)) for f in figures), r.trip or "", r.verdict.value,
                             "; ".join(c.describe() for c in r.failed_checks), r.log_path or ""])
    return path


def _cell(value: Any) -> Any:
    return "" if value is None else value


def plot_sweep(path: str | Path, results: Sequence[CaseResult], figure: str, x: str, y: str | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    keys = matrix_keys(results)
    for key in filter(None, (x, y)):
        if key not in keys:
            raise ConfigError(f"--x/--y: {key} is not a matrix key of this plan ({', '.join(keys) or 'none'})")
    if figure not in FIGURES:
        raise ConfigError(f"--figure: {figure} is not a figure a run reports")
    rest = [k for k in keys if k not in (x, y)]
    values = {k: sorted({dict(r.matrix_values)[k] for r in results if k in dict(r.matrix_values)}, key=_order)
              for k in keys}
    groups = list(itertools.product(*(values[k] for k in rest))) or [()]
    lookup = {tuple(dict(r.matrix_values).get(k) for k in keys): r for r in results}

    def measured(combo: dict[str, Any]) -> float:
        result = lookup.get(tuple(combo.get(k) for k in keys))
        value = result.summary.get(figure) if result is not None else None
        return float(value) if isinstance(value, (int, float)) and value is not None else math.nan

    def _tripped(combo: dict[str, Any]) -> bool:
        result = lookup.get(tuple(combo.get(k) for k in keys))
        return result is not None and result.trip is not None

    scale, unit = _scale(figure)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    if y is None:
        fig, ax = plt.subplots(figsize=(7, 4.5), dpi=90)
        for group in groups:
            fixed = dict(zip(rest, group, strict=True))
            ax.plot(values[x], [measured({**fixed, x: v}) * scale for v in values[x]], marker="o",
                    label=", ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in fixed.items()) or figure)
        ax.set_xlabel(x)
        ax.set_ylabel(f"{figure} [{unit}]")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
    else:
        columns = min(3, len(groups))
        rows = math.ceil(len(groups) / columns)
        fig, axes = plt.subplots(rows, columns, figsize=(4.6 * columns, 3.8 * rows), dpi=90, squeeze=False)
        grid_all = [[measured({x: vx, y: vy, **dict(zip(rest, g, strict=True))}) * scale for vx in values[x]]
                    for g in groups for vy in values[y]]
        finite = [v for row in grid_all for v in row if math.isfinite(v)]
        vmin, vmax = (min(finite), max(finite)) if finite else (0.0, 1.0)
        image = None
        for ax, group in zip(axes.flat, groups, strict=False):
            fixed = dict(zip(rest, group, strict=True))
            grid = np.array([[measured({**fixed, x: vx, y: vy}) * scale for vx in values[x]] for vy in values[y]])
            image = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis", vmin=vmin, vmax=vmax)
            ax.set_xticks(range(len(values[x])), [f"{v:g}" if isinstance(v, float) else str(v) for v in values[x]])
            ax.set_yticks(range(len(values[y])), [f"{v:g}" if isinstance(v, float) else str(v) for v in values[y]])
            for (i, j), value in np.ndenumerate(grid):
                tripped = _tripped({**fixed, x: values[x][j], y: values[y][i]})
                text = "n/a" if math.isnan(value) else f"{value:.3g}" + ("\ntrip" if tripped else "")
                ax.text(j, i, text, ha="center", va="center", fontsize=7,
                        color="white" if math.isnan(value) or value < (vmin + vmax) / 2 else "black")
            ax.set_xlabel(x)
            ax.set_ylabel(y)
            ax.set_title(", ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in fixed.items()) or figure, fontsize=9)
        for ax in list(axes.flat)[len(groups):]:
            ax.axis("off")
        if image is not None:
            fig.colorbar(image, ax=axes, label=f"{figure} [{unit}]")
    fig.suptitle(f"{figure} over {x}" + (f" x {y}" if y else ""), fontsize=11)
    fig.savefig(path, bbox_inches="tight")
    plt.close(fig)
    return path


def _order(value: Any) -> tuple[bool, Any]:
    """Numbers in order, then anything else by its text (a plan's matrix may mix them: [0, 1e-5, null])."""
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    return (not number, value if number else str(value))


def _scale(figure: str) -> tuple[float, str]:
    shown = show(figure, 1.0).split(" ", 1)
    unit = shown[1] if len(shown) > 1 else ""
    scale = float(shown[0]) if shown[0] != "n/a" else 1.0
    return scale, unit
