// A figure across jobs (GET /api/figures, oldest first): every point links to its job; the band of the
// last 20 runs (mean ± 2 standard deviations) is drawn and points outside it are marked.

import { get, query } from "./api.js";
import { linePlot } from "./chart.js";
import { el, fmtNumber, fmtTime, startPage, status } from "./layout.js";

const SCALE = { max_abs_error_m: [1e3, "mm"], rms_error_m: [1e3, "mm"], stuck_time_s: [1, "s"],
  lateness_p99_s: [1e6, "µs"], bus_load: [100, "%"] };
const BAND_RUNS = 20;

export function band(values) {
  const last = values.filter(Number.isFinite).slice(-BAND_RUNS);
  if (last.length < 2) return null;
  const mean = last.reduce((a, b) => a + b, 0) / last.length;
  const sd = Math.sqrt(last.reduce((a, b) => a + (b - mean) ** 2, 0) / (last.length - 1));
  return { low: mean - 2 * sd, high: mean + 2 * sd, mean };
}

function pointsOf(answer) {
  return (answer.points || []).map((p) => ({ job: p.job, when: p.at, value: Number(p.value) }))
    .filter((p) => Number.isFinite(p.value));
}

async function show() {
  const params = Object.fromEntries([...new FormData(document.getElementById("trend-form")).entries()].filter(([, v]) => v));
  history.replaceState(null, "", query(params));
  let points;
  try {
    points = pointsOf(await get(`/api/figures${query(params)}`));
  } catch (error) {
    return status(`figures: ${error.message}`, "error");
  }
  const [scale, unit] = SCALE[params.key] || [1, ""];
  const values = points.map((p) => p.value * scale);
  const b = band(values);
  const outside = values.map((v) => b !== null && (v < b.low || v > b.high));
  const plot = document.getElementById("trend-plot");
  plot.replaceChildren();
  const x = points.map((_, i) => i + 1);
  const flat = (v) => values.map(() => v);
  if (points.length) {
    linePlot(plot, {
      title: `${params.key} [${unit}] per job`, xLabel: "job (oldest first)", xSteps: true,
      x, ys: [values, outside.map((o, i) => (o ? values[i] : null)), flat(b ? b.low : null), flat(b ? b.high : null)],
      series: [
        { label: params.key, points: { show: true, size: 6 }, width: 1 },
        { label: "outside the band", stroke: "#d62728", width: 0, points: { show: true, size: 11, fill: "#d62728" } },
        { label: `band low (last ${BAND_RUNS})`, stroke: "#999999", dash: [5, 5] },
        { label: `band high (last ${BAND_RUNS})`, stroke: "#999999", dash: [5, 5] },
      ],
      hooks: { ready: [(u) => u.over.addEventListener("click", () => {
        const i = u.cursor.idx;
        if (i !== null && i !== undefined && points[i]) location.href = `/job.html?id=${encodeURIComponent(points[i].job)}`;
      })] },
    });
  }
  document.querySelector("#trend-points tbody").replaceChildren(...points.map((p, i) => el("tr", { "data-outside": String(outside[i]) },
    el("td", {}, el("a", { href: `/job.html?id=${encodeURIComponent(p.job)}`, text: `#${p.job}` })),
    el("td", { text: fmtTime(p.when) }), el("td", { text: `${fmtNumber(values[i], 4)} ${unit}` }),
    el("td", { text: outside[i] ? "outside" : "" }))));
  status(`${points.length} points${b ? `, band ${fmtNumber(b.low, 3)} … ${fmtNumber(b.high, 3)} ${unit}` : ""}`);
}

startPage("trends", () => {
  const form = document.getElementById("trend-form");
  for (const [key, value] of new URLSearchParams(location.search).entries()) {
    const input = form.elements.namedItem(key);
    if (input) input.value = value;
  }
  form.addEventListener("submit", (event) => { event.preventDefault(); show(); });
  show();
});
